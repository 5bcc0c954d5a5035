"""The Python API of drvid: the commands' work as functions returning objects.

=============================  ==================================================
function                       returns
=============================  ==================================================
:func:`fit`                    :class:`Fit`: parameters, covariance, fit %, the
                               params document, ``state_space()``, ``plot()``
:func:`read_params`            :class:`Model`: a params file's parameters,
                               ``state_space()``, ``to_yaml()``
:func:`validate`               :class:`Validation`: fit %, residual-test verdicts,
                               figures, the validation document
:func:`diagnose`               :class:`Diagnosis`: findings, the final model, the
                               diagnosis document
:func:`synth_speed`,           :class:`Controller`: gains, margins, poles,
:func:`synth_gearshift`        simulations, the controller document
=============================  ==================================================

Units are SI throughout: speeds in rad/s, torques and the load in Nm, times in s.
Errors are :class:`~driveline_id.errors.InputError` (bad data or files),
:class:`~driveline_id.errors.ConfigError` (a malformed params file or config) and
:class:`~driveline_id.errors.UsageError` (an impossible argument), each with the
message the command line would print. docs/api.md describes the API with examples.
"""

from .checks import Diagnosis, Validation, diagnose, validate
from .fitting import Fit, fit, fit_settings, plot_fit
from .model import Model, read_params
from .synth import Controller, synth_gearshift, synth_speed

__all__ = [
    "Controller", "Diagnosis", "Fit", "Model", "Validation",
    "diagnose", "fit", "fit_settings", "plot_fit", "read_params", "synth_gearshift",
    "synth_speed", "validate",
]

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

import importlib

#: name -> the module of this package that defines it; imported on first use, so
#: that a fit does not pay for importing validation, diagnosis and synthesis
_WHERE = {
    "Diagnosis": "checks", "Validation": "checks", "diagnose": "checks", "validate": "checks",
    "Fit": "fitting", "fit": "fitting", "fit_settings": "fitting", "plot_fit": "fitting",
    "Model": "model", "read_params": "model",
    "Controller": "synth", "synth_gearshift": "synth", "synth_speed": "synth",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_WHERE])

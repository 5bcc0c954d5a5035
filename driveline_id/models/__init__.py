"""Driveline models: components, Models 1-3, effects, composition by name.

>>> from driveline_id.models import build_model
>>> m = build_model("model1", gear=1)
>>> A, B, H, C = m.linearise(m.default_values())
"""

from .components import Chain, Inertia, Output, RoadLoad, SensorFilter, Shaft
from .library import (
    EFFECTS,
    OUTPUT_NAMES,
    PRESETS,
    DrivelineModel,
    ModelName,
    build_model,
    describe_models,
    parse_model_name,
    reads_through_cog_sensors,
)
from .parameters import PARAMETER_INFO, ParameterSpec


def lumped_parameters(model: DrivelineModel, vehicle=None, gear: int | None = None) -> dict:
    """Lumped parameters of ``model`` from a vehicle's physical set ((4.5), (4.8)).

    With ``vehicle``/``gear`` given, the model is rebuilt for that gear's ratios.
    """
    if vehicle is not None or gear is not None:
        model = build_model(model.name, gear=gear if gear is not None else model.gear,
                            vehicle=vehicle if vehicle is not None else model.vehicle)
    return model.default_values()


__all__ = [
    "Chain", "Inertia", "Output", "RoadLoad", "SensorFilter", "Shaft",
    "EFFECTS", "OUTPUT_NAMES", "PRESETS", "DrivelineModel", "ModelName",
    "build_model", "describe_models", "parse_model_name", "reads_through_cog_sensors",
    "lumped_parameters",
    "PARAMETER_INFO", "ParameterSpec",
]

"""Scenarios: the TOML files that set up a closed-loop run, their schema and the packaged ones.

``load(ref)`` reads a packaged name or a ``.toml`` path into a frozen :class:`Scenario` (every default
filled in, unknown or malformed fields refused with the file and dotted field named); ``replace``
applies ``--set``-style overrides; ``packaged()`` lists the files in ``packaged/``. ``schema`` is the one
definition of every field (type, default, bounds, unit), which the controller FMU's parameters also use.
``sweep`` reads sweep files (a base scenario, grid and random axes over its dotted fields) and expands
them into runs; the packaged ones are in ``sweeps/``.
"""

from rcm_cosim.scenario.loader import (ARM_FMUS, CONTROLLERS, DISTURBANCES, PROFILES, SCHEMA, ControllerConfig,
                                       Disturbance, Patient, Plant, Scenario, ScenarioError, arm_parameters,
                                       check_geometry, from_table, load, lwr_parameters, packaged, plant_link_set,
                                       replace, wall_parameters)
from rcm_cosim.scenario.schema import FMU_OWNERS, fmu_owner

__all__ = ["ARM_FMUS", "CONTROLLERS", "DISTURBANCES", "FMU_OWNERS", "PROFILES", "SCHEMA", "ControllerConfig",
           "Disturbance", "Patient", "Plant", "Scenario", "ScenarioError", "arm_parameters", "check_geometry",
           "fmu_owner", "from_table", "load", "lwr_parameters", "packaged", "plant_link_set", "replace",
           "wall_parameters"]

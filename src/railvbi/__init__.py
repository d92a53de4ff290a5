"""railvbi: railway vehicle-bridge interaction with localized Lagrange multipliers.

Each train vehicle and the bridge are separate linear subsystems, integrated on their own and
joined every time step by one small interface solve (docs: Theory). The Python API does what the
command line does, with the same checks, exceptions and messages::

    import railvbi

    sc = railvbi.load_scenario("scenarios/yang-yau-sprung-mass.toml", {"run.speed": 30.0})
    result = railvbi.run(sc)                       # plausibility and work checks included
    result["bridge.uz@12.5"].min()                 # a history column, as a numpy array
    result.summary["max_abs"]                      # summary.json, as a dict
    result.figures()["deck.png"]                   # the plots, as matplotlib Figures

    table = railvbi.sweep("scenarios/hslm-20m-simply-supported.toml", ["HSLM-A1"], "200:300:10")
    table.column("az_filt_max")                    # the envelopes, in memory

Functions: :func:`load_scenario`, :func:`run`, :func:`sweep`, :func:`modes`, :func:`train`,
:func:`trains`, :func:`plot`, :func:`export_bridge`; EN helpers: :func:`filter_acceleration`,
:func:`acceleration_cutoff`,
:func:`damping_lower_bound`, :func:`additional_damping`, :func:`comfort_level`,
:func:`resonance_speeds`. Exceptions: :class:`RailvbiError` (base), :class:`InputError` (bad
input: exit status 2 on the command line), :class:`RunError` (a failed run: exit status 1);
warnings: :class:`RailvbiWarning`.

Nothing heavy is imported until it is used: ``import railvbi`` loads no numpy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from railvbi._version import __version__
from railvbi.errors import InputError, RailvbiError, RunError

if TYPE_CHECKING:
    from railvbi._api import (
        RailvbiWarning,
        export_bridge,
        load_scenario,
        modes,
        plot,
        run,
        sweep,
        train,
        trains,
    )
    from railvbi.analysis.results import RunResult
    from railvbi.scenario.model import Scenario
    from railvbi.scenario.schema import ScenarioError
    from railvbi.standards.en1991 import (
        acceleration_cutoff,
        additional_damping,
        comfort_level,
        damping_lower_bound,
        filter_acceleration,
        resonance_speeds,
    )
    from railvbi.sweeps.execute import SweepResult

# name -> the module that defines it (imported on first use)
_LAZY = {
    "RailvbiWarning": "railvbi._api",
    "export_bridge": "railvbi._api",
    "load_scenario": "railvbi._api",
    "modes": "railvbi._api",
    "plot": "railvbi._api",
    "run": "railvbi._api",
    "sweep": "railvbi._api",
    "train": "railvbi._api",
    "trains": "railvbi._api",
    "RunResult": "railvbi.analysis.results",
    "Scenario": "railvbi.scenario.model",
    "ScenarioError": "railvbi.scenario.schema",
    "SweepResult": "railvbi.sweeps.execute",
    "acceleration_cutoff": "railvbi.standards.en1991",
    "additional_damping": "railvbi.standards.en1991",
    "comfort_level": "railvbi.standards.en1991",
    "damping_lower_bound": "railvbi.standards.en1991",
    "filter_acceleration": "railvbi.standards.en1991",
    "resonance_speeds": "railvbi.standards.en1991",
}

__all__ = [
    "InputError",
    "RailvbiError",
    "RailvbiWarning",
    "RunError",
    "RunResult",
    "Scenario",
    "ScenarioError",
    "SweepResult",
    "__version__",
    "acceleration_cutoff",
    "additional_damping",
    "comfort_level",
    "damping_lower_bound",
    "export_bridge",
    "filter_acceleration",
    "load_scenario",
    "modes",
    "plot",
    "resonance_speeds",
    "run",
    "sweep",
    "train",
    "trains",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'railvbi' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # the next access is a plain lookup
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

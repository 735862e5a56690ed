"""Names that option help texts list, declared here so that ``agvtrack --help`` imports none of
the modules that implement them (``agvtrack.nn`` and ``agvtrack.optim`` load numpy and take
longer to import than the whole help text takes to print).

Each tuple equals the one of its implementing module, in the same order; a test holds them
equal (``tests/report/test_import_isolation.py``).
"""

from __future__ import annotations

__all__ = [
    "CONTROLLERS",
    "CONTROLLER_NEEDS",
    "DAMPING_RULES",
    "RACE_INITIALISATIONS",
    "RACE_OPTIMIZERS",
    "RACE_POLICIES",
    "TRAINING_ALGORITHMS",
    "TRANSFER_FUNCTIONS",
]

#: :data:`agvtrack.control.CONTROLLER_NAMES`: the registry (``agvtrack simulate --controller``).
CONTROLLERS: tuple[str, ...] = (
    "pid",
    "fopid",
    "kanayama",
    "nn",
    "nn_tracker",
    "open_loop",
    "lqr",
    "pure_pursuit",
    "nmpc",
    "nn_preview",
)
#: What a controller needs beyond its defaults, said beside its name in the help text.
CONTROLLER_NEEDS: dict[str, str] = {
    "nn": "needs --orientation and --velocity",
    "open_loop": "needs --voltages",
    "nmpc": "needs the nmpc extra",
}

#: :data:`agvtrack.nn.ALGORITHMS`: the training algorithms of ``agvtrack train --algorithm``.
TRAINING_ALGORITHMS: tuple[str, ...] = (
    "lm",
    "br",
    "gauss-newton",
    "newton",
    "gd",
    "gdm",
    "gda",
    "gdx",
    "adam",
)
#: The keys of :data:`agvtrack.nn.TRANSFER_FUNCTIONS` (``agvtrack train --transfer``).
TRANSFER_FUNCTIONS: tuple[str, ...] = ("tansig", "logsig", "purelin", "poslin")
#: :data:`agvtrack.optim.lm.DAMPING_RULES` (``agvtrack train --damping``).
DAMPING_RULES: tuple[str, ...] = ("matlab", "nielsen", "delayed")
#: :data:`agvtrack.experiments.race.OPTIMIZERS` (``agvtrack race --optimizers``).
RACE_OPTIMIZERS: tuple[str, ...] = ("lm", "adam", "cma", "ppo", "sac")
#: :data:`agvtrack.experiments.race.INITIALISATIONS` (``agvtrack race --init``).
RACE_INITIALISATIONS: tuple[str, ...] = ("imitation", "scratch")
#: :data:`agvtrack.experiments.race.POLICIES` (``agvtrack race --policy``).
RACE_POLICIES: tuple[str, ...] = ("nn_tracker", "nn_preview")

"""The names of the compiled closed loop's controller families (defined here once).

A packer (:mod:`agvtrack.sim.kernels`, :mod:`agvtrack.sim.neural_kernels`) names the family
of the :class:`~agvtrack.sim.kernels.KernelSpec` it builds; :data:`agvtrack.sim._loops.LOOPS`
maps each name to its compiled loops. Importing this module loads no numba.
"""

from __future__ import annotations

FAMILY_TWO_LOOP = "two_loop"
FAMILY_KANAYAMA = "kanayama"
FAMILY_LQR = "lqr"
FAMILY_PURE_PURSUIT = "pure_pursuit"
FAMILY_NEURAL = "neural"
FAMILY_NN_TRACKER = "nn_tracker"
FAMILY_ONLINE_NEURAL = "online_neural"
FAMILY_TEACHER_RECORD = "teacher_record"
FAMILY_NN_PREVIEW = "nn_preview"
#: Not a controller: recorded voltages played back (:class:`agvtrack.sim.kernels.VoltageReplay`).
FAMILY_REPLAY = "replay"

FAMILIES = (
    FAMILY_TWO_LOOP,
    FAMILY_KANAYAMA,
    FAMILY_LQR,
    FAMILY_PURE_PURSUIT,
    FAMILY_NEURAL,
    FAMILY_NN_TRACKER,
    FAMILY_ONLINE_NEURAL,
    FAMILY_TEACHER_RECORD,
    FAMILY_NN_PREVIEW,
    FAMILY_REPLAY,
)

"""Teacher data are recorded from an ordinary closed-loop run of the teacher."""

import numpy as np

from agvtrack.control.fopid import FOPIDController
from agvtrack.experiments.dataset import record_teacher
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, Lemniscate
from agvtrack.vehicle import Vehicle


def test_recorded_errors_are_those_of_a_plain_run_even_when_the_actuator_saturates():
    # A 6 V limit clips the FOPID from the start: the recording must tell the teacher's
    # anti-windup, as simulate does for any controller (the first recorder did not).
    refs = [Circle(duration=3.0), Lemniscate(size=2.0, period=60.0, duration=3.0)]
    data = record_teacher(
        FOPIDController.default("paper"),
        Vehicle(),
        duration=3.0,
        members_per_reference=2,
        test_per_reference=1,
        measurement_noise=None,
        voltage_limit=6.0,
        references=refs,
        seed=4,
    )
    n = data.t.size
    for member, (which, offset) in enumerate(zip(data.member_reference, data.offsets, strict=True)):
        ref = refs[which]
        state0 = np.zeros(Vehicle().n_states)
        state0[:3] = np.asarray(ref.initial_pose) + offset
        run = simulate(
            Vehicle(),
            FOPIDController.default("paper"),
            ref,
            initial_state=state0,
            voltage_limit=6.0,
        )
        np.testing.assert_allclose(
            data.errors["heading"][member], run.heading_error[0, :n], atol=1e-12
        )
        np.testing.assert_allclose(data.errors["speed"][member], run.speed_error[0, :n], atol=1e-12)

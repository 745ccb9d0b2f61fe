"""What the two ways of advancing a run share: their parts, and what a discarded step means.

`FixedStepping` (the grid k·h) and `AdaptiveStepping` (step doubling) both take communication
steps with the same `CommunicationStep` on the same `RunState`, record through the same
`Recording`, and treat an FMU that discards a step the same way (`undo_discard`); only how they
choose the next step differs.
"""

from __future__ import annotations

from dataclasses import dataclass

from .communication_step import CommunicationStep
from .errors import FMUError
from .options import MasterOptions
from .plan import Plan
from .recording import Recording
from .run_state import RunState, Snapshot, keeps_final_point, rollback


@dataclass(eq=False)
class Stepping:
    """The parts a stepping strategy advances: the plan, the run's state, the step, the record."""

    plan: Plan
    state: RunState
    options: MasterOptions
    step: CommunicationStep
    recording: Recording

    def undo_discard(self, snap: Snapshot, error: FMUError, can_retry: bool) -> None:
        """Roll the system back to `snap` after `error`, or raise it when the step is not redone.

        A step is redone smaller only if an FMU discarded it (`retryable`) and the caller
        `can_retry` (not at h_min, not on a fixed-step FMU's grid). A termination is raised
        too, but after the rollback, so the system it leaves is consistent — unless a single
        FMU's last successful time inside the step gives the run a final point to record
        (`keeps_final_point`), which the rollback would lose.
        """
        slaves, state = self.plan.slaves, self.state
        if not (error.retryable or error.terminated) or keeps_final_point(slaves, state, error):
            raise error
        rollback(slaves, state, snap)
        if error.terminated or not can_retry:
            raise error
        state.counters["discarded_steps"] += 1

"""The controller's side of replanning: which plan drives which step (no rclpy).

A controller follows the plans a replanner hands on (``deploy.replan.Plan``: a plan id, the
first step it applies to, the feedforward ``k_t`` of the steps ``first..T-1``). ``PlanBook``
holds them and decides, per command, the feedforward row to use:

* **Step boundaries.** A plan that arrives is kept *pending*; the command of step ``k`` adopts
  the newest pending plan whose first step is ``<= k`` when that command is decided, so the
  feedforward never changes within a step.
* **Late plans.** A plan whose first step has passed (it arrived late) is used from the current
  step: row ``k - first``, its first ``k - first`` rows dropped.
* **Early plans** (first step still ahead) wait for their step; the plan in force goes on.
* **Stale plans.** A plan whose id is not newer than the one in force or than a pending one is
  ignored (out of order); so is a plan for another horizon or input count.
* **A replanner that stops** leaves the book on its last plan to the horizon: the policy never
  stops because planning did.

Each adoption is counted (``replans``) with its latency (``plan_latency_ms``): from the plan's
stamp (the time of the step its delay counts from, ns on the node's clock) to the command that
first used it, and with its step (``adopted_steps``: the replanning rate as the robot sees it).
"""

from __future__ import annotations

import numpy as np

from .replan import Plan


class PlanBook:
    """See the module docstring.

    Parameters
    ----------
    kff : (T, m) array
        The learned feedforward: plan 0, from step 0.
    """

    def __init__(self, kff: np.ndarray):
        kff = np.asarray(kff, dtype=float)
        if kff.ndim != 2:
            raise ValueError(f"kff must be (T, m), got shape {kff.shape}")
        self.T, self.m = kff.shape
        self.current = Plan(0, 0, kff)
        self.pending: list[Plan] = []
        #: latency in ms of every adopted plan (stamp to first use)
        self.latencies_ms: list[float] = []
        #: the step of every adoption (the command that first used the plan)
        self.adopted_steps: list[int] = []
        #: plans refused by ``offer`` (stale id or wrong shape)
        self.refused = 0

    @property
    def replans(self) -> int:
        """How many plans were adopted (plan 0 not counted)."""
        return len(self.latencies_ms)

    def offer(self, plan: Plan) -> bool:
        """A plan arrived; True if it is kept (pending until a command adopts it)."""
        newest = max([self.current.plan_id] + [p.plan_id for p in self.pending])
        if (plan.plan_id <= newest or plan.kff.shape[1] != self.m
                or plan.last_step != self.T):
            self.refused += 1
            return False
        self.pending.append(plan)
        return True

    def feedforward(self, k: int, now_ns: int) -> np.ndarray:
        """``k_k (m,)`` for the command of step ``0 <= k < T`` decided at ``now_ns``.

        Adopts the newest pending plan with ``first <= k`` (older pending ones are dropped).
        """
        if not 0 <= k < self.T:
            raise ValueError(f"step {k} outside 0..{self.T - 1}")
        due = [p for p in self.pending if p.first_step <= k]
        if due:
            plan = max(due, key=lambda p: p.plan_id)
            self.pending = [p for p in self.pending if p.plan_id > plan.plan_id]
            self.current = plan
            self.latencies_ms.append((int(now_ns) - int(plan.stamp_ns)) / 1e6)
            self.adopted_steps.append(int(k))
        p = self.current
        if k < p.first_step:
            raise ValueError(f"step {k} is before the first step {p.first_step} of plan "
                             f"{p.plan_id} in force (a new start needs a new PlanBook)")
        return p.kff[k - p.first_step]

    def latency_stats(self) -> dict:
        """``{median, max}`` of the adopted plans' latencies (ms); None without any."""
        if not self.latencies_ms:
            return {"median": None, "max": None}
        a = np.asarray(self.latencies_ms)
        return {"median": float(np.median(a)), "max": float(a.max())}

r"""Signal temporal logic: the PPC fragment, its exact robustness and its smooth gradient.

The fragment (paper Eq. elementarySTL) is

.. math::

    \psi := \mu \mid \psi_1 \wedge \psi_2, \qquad
    \phi := G_{[a,b]}\psi \mid F_{[a,b]}\psi \mid F_{[a,b]} G_{[c,d]}\psi, \qquad
    \varphi := \phi_1 \wedge \dots \wedge \phi_M .

Symbols
-------
===============  =====================  ==================================================
paper            code                   meaning
===============  =====================  ==================================================
``h^mu(x)``      ``Predicate.h``        predicate function, true where ``h >= 0``
``psi``          ``Conjunction``        non-temporal formula (conjunction of predicates)
``phi_i``        ``Temporal``           temporal formula, one subtask
``varphi``       ``Task``               the whole task, conjunction of the ``phi_i``
``rho^psi(t)``   ``rho_psi``            per-time robustness of ``psi``, shape (..., T+1, M)
``rho^varphi``   ``robustness``         robustness at time 0, shape (...)
``T``            ``T``                  number of steps; a trace has ``T + 1`` samples
``dt``           ``dt``                 seconds per step
===============  =====================  ==================================================

States stack the robots in order, ``x = [p_1; p_2; ...]``: robot ``i`` (1-based in files and
STL strings, 0-based in code) owns columns ``2i, 2i+1``.

Every predicate is affine in one 2-vector built from the robots' positions,
``v(x) = sum_j w_j p_j - c``:

* ``norm_le``: ``h = r - |v|`` (a robot within a disc, two robots at most ``r`` apart, a robot
  near the centroid of others);
* ``norm_ge``: ``h = |v| - r`` (outside a disc, at least ``r`` apart, away from a centroid);
* ``linear``: ``h = a . v - r`` with ``c = 0`` (a half-plane; with a unit ``a`` it is the signed
  distance to the boundary line).

Decisions (docs/decisions.md §8)
--------------------------------
* Evaluation uses the exact min/max robustness. The smooth conjunction
  ``-ln sum_j exp(-rho_j)`` is used only by the PPC base law (``Conjunction.smooth``), both for
  the value inside ``xi`` and its gradient, so the law acts on one differentiable function.
  For a single predicate the two coincide.
* The gradient of ``|v|`` at ``v = 0`` is taken as zero.
* Time bounds are seconds. ``[a, b]`` covers the samples ``k`` with ``a <= k dt <= b`` (with a
  1e-9 relative tolerance for rounding); ``inf`` and any bound past the horizon end at ``T``
  (finite-trace semantics: windows are clipped to the trace). A window that starts after the
  horizon is rejected when the task is bound to a horizon.
* ``F[a,b] G[c,d] psi`` is ``max_{t1 in [a,b]} min_{t2 in [t1+c, t1+d]} rho^psi(t2)``, computed in
  O(T) with suffix minima (``d = inf``) or a sliding minimum.
* NaN (a state that never came, a diverged rollout) is never satisfaction: a NaN predicate makes
  its conjunction NaN, and a NaN anywhere in the samples an operator reads makes the operator
  NaN (as numpy's ``min``, ``max`` and ``minimum.accumulate`` propagate it).

Two implementations
-------------------
``Conjunction.robustness`` and ``Temporal.robustness_from_psi`` are the readable numpy version
(the van Herk / Gil-Werman ``sliding_min`` for a bounded inner ``G``). ``Task`` evaluates with
compiled kernels: ``trace_robustness`` takes one trace from the states to ``rho^psi`` (column
by column, vectorised over time), each subtask's robustness and the task's, and
``temporal_robustness`` does the temporal part from a given ``rho^psi``; the batch kernels run
them in parallel over traces, a single trace calls them directly (no thread start). The
tables they take are built once per task: ``Task.flat`` (the predicates) and ``Task.windows``
(per subtask its operator code and sample windows). Max and min do not round, so the two
implementations agree exactly on the same ``rho^psi`` (test_stl checks).
"""

from __future__ import annotations

from .kernels import predicate_v_cols, temporal_robustness, trace_robustness
from .predicates import LINEAR, NORM_GE, NORM_LE, Conjunction, Predicate, smooth_min
from .task import FlatPredicates, Task, window_table
from .temporal import OP_F, OP_FG, OP_G, Temporal, sliding_min

__all__ = ["Conjunction", "FlatPredicates", "LINEAR", "NORM_GE", "NORM_LE", "OP_F", "OP_FG",
           "OP_G", "Predicate", "Task", "Temporal", "predicate_v_cols", "sliding_min",
           "smooth_min", "temporal_robustness", "trace_robustness", "window_table"]

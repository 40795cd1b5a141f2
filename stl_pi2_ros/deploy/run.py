"""A trained run directory, loaded for deployment and checked for consistency.

Deployment reads only the run directory that ``stl-pi2 train`` (or the learner node) wrote
(``runlog.RunRecorder``)::

    RUN_DIR/scenario.yaml   the scenario the policy was trained on
    RUN_DIR/summary.json    base law, status, the final iteration and its robustness
    RUN_DIR/theta.npz       theta (T, m) of that iteration

No other file is consulted (not the ``scenario_file`` the summary names, which may have
changed since): a run directory that lacks one of these files, or whose files disagree, is
refused with a ``ConfigError`` that names the file, the value and what was expected.

Symbols
-------
==============  ===========  ==============================================================
paper           code         meaning
==============  ===========  ==============================================================
``theta_t``     ``theta``    learned feedforward increments, (T, m)
``k_t``         ``kff``      feedforward ``k_t = sum_{t' <= t} theta_t'``, (T, m)
``u_hat``       ``law``      the base law the policy was trained with (``BaseLaw``)
==============  ===========  ==============================================================
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.control_laws import LAW_CODES, BaseLaw
from ..errors import ConfigError
from ..scenario.loader import Scenario, load_scenario

#: Training statuses whose ``theta.npz`` no longer changes.
SETTLED = ("finished", "interrupted", "failed")


@dataclass(frozen=True, eq=False)
class DeployedRun:
    """The learned policy of a run directory.

    Attributes
    ----------
    run_dir : Path
    scenario : Scenario
        From ``RUN_DIR/scenario.yaml``.
    law : BaseLaw
        The base law of ``summary.json``.
    theta : (T, m) array
    kff : (T, m) array
        ``cumsum(theta)`` along time, computed as the training rollout computes it.
    iteration : int
        The PI^2 iteration of ``theta``.
    summary : dict
        ``summary.json`` as read.
    """

    run_dir: Path
    scenario: Scenario
    law: BaseLaw
    theta: np.ndarray
    kff: np.ndarray
    iteration: int
    summary: dict

    @property
    def status(self) -> str:
        return self.summary.get("status", "")

    @property
    def expected(self) -> dict | None:
        """``summary.json``'s final ``{cost, robustness, ...}`` (noise-free), or None."""
        return self.summary.get("final")


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def load_run(run_dir) -> DeployedRun:
    """Load the policy of a run directory for deployment.

    Parameters
    ----------
    run_dir : str or Path

    Returns
    -------
    DeployedRun

    Raises
    ------
    ConfigError
        If the directory or one of its files is missing, or the files disagree with each other
        (another scenario, another horizon, a theta of another iteration, a run still being
        trained, a non-finite theta).
    """
    run_dir = Path(run_dir).expanduser()
    if not run_dir.is_dir():
        raise ConfigError(f"run_dir = {str(run_dir)!r}: no such directory (expected the output "
                          f"directory of 'stl-pi2 train', e.g. runs/consensus-ppc-s0)")
    files = {name: run_dir / name for name in ("summary.json", "scenario.yaml", "theta.npz")}
    missing = [name for name, p in files.items() if not p.is_file()]
    if missing:
        raise ConfigError(f"run_dir = {str(run_dir)!r}: missing {', '.join(missing)}; a run "
                          f"directory of 'stl-pi2 train' holds summary.json, scenario.yaml and "
                          f"theta.npz, and deployment reads nothing else")
    summary = _read_json(files["summary.json"])
    scenario = load_scenario(files["scenario.yaml"])

    status = summary.get("status")
    if status not in SETTLED:
        raise ConfigError(f"{files['summary.json']}: status = {status!r}: expected one of "
                          f"{list(SETTLED)} (a run still being trained rewrites theta.npz)")
    if summary.get("scenario") != scenario.name:
        raise ConfigError(f"{files['summary.json']}: scenario = {summary.get('scenario')!r}, but "
                          f"scenario.yaml is {scenario.name!r}")
    if summary.get("stl") != scenario.stl:
        raise ConfigError(f"{files['summary.json']}: stl = {summary.get('stl')!r} differs from "
                          f"the task of scenario.yaml, {scenario.stl!r} (was scenario.yaml "
                          f"edited after training?)")
    law_name = summary.get("base_law")
    if law_name not in LAW_CODES:
        raise ConfigError(f"{files['summary.json']}: base_law = {law_name!r}: expected one of "
                          f"{sorted(LAW_CODES)}")
    law = scenario.law(law_name)

    try:
        with np.load(files["theta.npz"]) as z:
            arrays = {k: np.array(z[k]) for k in ("theta", "iteration") if k in z.files}
            names = z.files
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise ConfigError(f"{files['theta.npz']}: not a readable .npz file ({e})") from None
    if "theta" not in arrays:
        raise ConfigError(f"{files['theta.npz']}: no array 'theta' (has {names})")
    theta = np.asarray(arrays["theta"], dtype=float)
    iteration = int(arrays["iteration"]) if "iteration" in arrays else None
    if theta.shape != (scenario.T, scenario.m):
        raise ConfigError(f"{files['theta.npz']}: theta has shape {theta.shape}, expected "
                          f"(T, m) = ({scenario.T}, {scenario.m}) for scenario {scenario.name}")
    if not np.all(np.isfinite(theta)):
        bad = np.argwhere(~np.isfinite(theta))[:3].tolist()
        raise ConfigError(f"{files['theta.npz']}: theta is not finite at (t, input) {bad}")
    final = summary.get("final")
    if iteration is not None and isinstance(final, dict) and "iteration" in final \
            and final["iteration"] != iteration:
        raise ConfigError(f"{files['theta.npz']}: iteration = {iteration}, but summary.json's "
                          f"final entry is iteration {final['iteration']}")
    # the training rollout's k_t: Scenario.rollout takes cumsum along the time axis
    kff = np.ascontiguousarray(np.cumsum(theta, axis=0))
    return DeployedRun(run_dir=run_dir, scenario=scenario, law=law, theta=theta, kff=kff,
                       iteration=-1 if iteration is None else iteration, summary=summary)

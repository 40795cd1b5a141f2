"""What a run needs to resume, on disk after every batch: ``RUN_DIR/checkpoint.npz``.

``stl-pi2 train --resume RUN_DIR`` and the learner's ``resume:=true`` continue an interrupted
run (Ctrl-C, SIGTERM, SIGKILL, a power cut) from its last complete batch and end with the same
bits as a run that was never interrupted. ``runlog.RunRecorder`` writes the checkpoint and reads
it back; this module holds the file format, the atomic writes and the fingerprint.

The file (``numpy.savez``, no pickles) holds ``runner.Trainer.state``: the arrays as they are
(``pi2.block0.theta``, ``pi2.block0.cov``, ``entry_theta``, ...) and one array ``meta``, a JSON
string with the scalars (the history, the generators' ``bit_generator.state``, Nesterov's
``alpha``, the counts, ...), the episodes complete at that point and the fingerprint.

Every file of a run directory is written atomically: to a temporary file in the same
directory, flushed and ``fsync``-ed, moved over the old one with ``os.replace`` and the
directory ``fsync``-ed, so that after a crash or a power cut a file is either the old one or the
new one, whole. The checkpoint of a batch is written by the recorder's episode thread after the
episodes handed over before it, so a checkpoint on disk implies that its episodes are complete;
an episode cut by the crash is a ``.mcap.part`` file, which resuming discards (the resumed run
writes that episode again).

The fingerprint says what the run computes: the scenario (name and a SHA-256 of its file),
every method setting's value (``RunRecorder.settings``: the PI^2 settings, base law, seed,
``record_every``), ``learning`` and the package version. Resuming with any of them different
is refused, naming the first that differs.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from .._version import __version__
from ..errors import ConfigError, RecordingError

#: name of the checkpoint in a run directory
CHECKPOINT = "checkpoint.npz"
#: format of the checkpoint (a resumed run refuses another)
FORMAT = 1


def fsync_dir(path) -> None:
    """``fsync`` a directory, so that a rename in it survives a power cut (POSIX)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path, write) -> Path:
    """Write ``path`` atomically: ``write(f)`` fills a temporary binary file beside it, which
    is flushed, ``fsync``-ed and moved over ``path``; then the directory is ``fsync``-ed.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)
    return path


def finish_file(tmp, path) -> Path:
    """Make a file written elsewhere (``tmp``) durable and move it to ``path`` atomically."""
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(Path(path).parent)
    return Path(path)


def file_sha256(path) -> str | None:
    """SHA-256 of a file's bytes, or None when ``path`` is not a file."""
    if not path or not Path(path).is_file():
        return None
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def fingerprint(scenario, settings: dict, learning: str) -> dict:
    """What a resumed run must share with the saved one (JSON-able, compared key by key).

    Parameters
    ----------
    scenario : Scenario
        Its name and the SHA-256 of its file (``scenario.source``).
    settings : dict
        ``RunRecorder.settings()``: ``{name: {"value": v, "from": origin}}``; only the values
        count (``--iterations 6`` and ``--set iterations=6`` are the same run).
    learning : str
    """
    values = {k: v["value"] for k, v in settings.items()}
    # through JSON, as it is read back: tuples become lists on both sides
    return json.loads(json.dumps({
        "scenario": scenario.name, "scenario_sha256": file_sha256(scenario.source),
        "settings": values, "learning": learning, "package_version": __version__}))


def _difference(saved: dict, mine: dict) -> str | None:
    """The first difference of two fingerprints, said in words; None if they agree."""
    if saved.get("scenario") != mine["scenario"]:
        return f"scenario {saved.get('scenario')!r} there, {mine['scenario']!r} here"
    if saved.get("scenario_sha256") != mine["scenario_sha256"]:
        return "the scenario file's contents differ (SHA-256)"
    if saved.get("package_version") != mine["package_version"]:
        return (f"package version {saved.get('package_version')} there, "
                f"{mine['package_version']} here")
    if saved.get("learning") != mine["learning"]:
        return f"learning {saved.get('learning')!r} there, {mine['learning']!r} here"
    theirs, ours = saved.get("settings") or {}, mine["settings"]
    for k in sorted(set(theirs) | set(ours)):
        if theirs.get(k, "<unset>") != ours.get(k, "<unset>"):
            return (f"setting {k} = {theirs.get(k, '<unset>')!r} there, "
                    f"{ours.get(k, '<unset>')!r} here")
    return None if saved == mine else "the fingerprints differ"


def save(run_dir, mark: dict, scalars: dict, arrays: dict, episodes: list[str]) -> Path:
    """Write ``RUN_DIR/checkpoint.npz`` atomically.

    Parameters
    ----------
    run_dir : path
    mark : dict
        The run's ``fingerprint``.
    scalars, arrays : dict
        ``Trainer.state()``.
    episodes : list of str
        Names of the episode files complete at this point.
    """
    meta = {"format": FORMAT, "fingerprint": mark, "state": scalars, "episodes": list(episodes)}
    text = json.dumps(meta)
    if "meta" in arrays:
        raise ValueError("an array of the state is called 'meta'")
    return atomic_write(Path(run_dir) / CHECKPOINT,
                        lambda f: np.savez(f, meta=np.array(text), **arrays))


def load(run_dir, mark: dict) -> tuple[dict, dict, list[str]]:
    """Read ``RUN_DIR/checkpoint.npz`` back: ``(scalars, arrays, episodes)``.

    Raises
    ------
    ConfigError
        No checkpoint, or one of another run (``mark`` differs: the message names what).
    RecordingError
        A checkpoint that cannot be read.
    """
    run_dir = Path(run_dir)
    path = run_dir / CHECKPOINT
    if not path.is_file():
        raise ConfigError(f"cannot resume {run_dir}: no {CHECKPOINT} there (not a run "
                          f"directory of stl-pi2 {__version__}, or it was cut before its first "
                          f"batch); start it afresh")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except (OSError, ValueError, KeyError, EOFError) as e:
        raise RecordingError(f"{path}: cannot read the checkpoint ({e})") from None
    if meta.get("format") != FORMAT:
        raise ConfigError(f"cannot resume {run_dir}: checkpoint format "
                          f"{meta.get('format')!r}, this version reads {FORMAT}")
    why = _difference(meta.get("fingerprint") or {}, mark)
    if why is not None:
        raise ConfigError(f"cannot resume {run_dir}: it holds another run: {why}; "
                          f"resume it with the command that started it")
    return meta["state"], arrays, list(meta["episodes"])

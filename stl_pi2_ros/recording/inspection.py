"""``stl-pi2 inspect``: topics, counts, QoS and episode metadata of any ROS 2 MCAP file."""

from __future__ import annotations

import json
import os
from pathlib import Path as FsPath
from typing import Any, Mapping

from ..errors import RecordingError


def _qos_summary(yaml_text: str) -> str:
    fields = {}
    for line in yaml_text.splitlines():
        line = line.strip().lstrip("- ")
        if ":" in line:
            key, _, val = line.partition(":")
            if val.strip():
                fields.setdefault(key.strip(), val.strip())
    if not fields:
        return ""
    rel = fields.get("reliability", "?")
    dur = fields.get("durability", "?")
    hist = fields.get("history", "?")
    depth = fields.get("depth", "?")
    return f"{rel}/{dur}/{hist}({depth})"


def _scan(f) -> tuple:
    """Linear scan of an MCAP without a usable summary, stopping at a damaged tail.

    Returns channels, schemas, message counts, metadata records and the
    number of chunks.
    """
    from mcap.records import Channel, Chunk, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    channels, schemas, counts, records = {}, {}, {}, []
    times = []
    n_chunks = 0
    f.seek(0)
    try:
        for record in StreamReader(f, skip_magic=False, record_size_limit=1 << 30).records:
            inner = [record]
            if isinstance(record, Chunk):
                n_chunks += 1
                inner = list(breakup_chunk(record))
            for r in inner:
                if isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Message):
                    counts[r.channel_id] = counts.get(r.channel_id, 0) + 1
                    times.append(r.log_time)
                elif isinstance(r, Metadata):
                    records.append(r)
    except Exception:  # truncated or damaged tail: keep what was read
        pass
    t = (min(times), max(times)) if times else (0, 0)
    return channels, schemas, counts, records, n_chunks, t


def inspect(path: str | os.PathLike) -> dict:
    """Summarise an MCAP file (any ROS 2 MCAP; episode metadata if present).

    A finished file is summarised from its summary section; a file without
    one (e.g. a writer killed with SIGKILL) is scanned linearly up to its
    damaged tail and reported with ``complete = False``.

    Returns
    -------
    dict
        Keys ``path``, ``file_size_bytes``, ``complete``, ``profile``,
        ``library``, ``message_count``, ``start_s``, ``end_s``,
        ``duration_s``, ``chunk_count``, ``topics`` (list of dicts with
        ``topic``, ``type``, ``count``, ``encoding``, ``schema_encoding``,
        ``qos``, ``type_hash``), ``metadata_records`` (names), ``episode``
        (the episode metadata dict or None) and ``dt`` (s, or None).
    """
    from mcap.reader import make_reader

    path = FsPath(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file; expected an MCAP file")
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            header = reader.get_header()
        except Exception as exc:          # mcap's own types: InvalidMagic, EndOfFile, ...
            raise RecordingError(f"{path}: not an MCAP file ({type(exc).__name__})") from None
        try:
            summary = reader.get_summary()
        except Exception:  # no footer: unfinished file
            summary = None
        if summary is not None and summary.statistics is not None:
            st = summary.statistics
            counts = dict(st.channel_message_counts)
            t0, t1 = st.message_start_time, st.message_end_time
            chunks = st.chunk_count
            channels, schemas = summary.channels, summary.schemas
            meta = list(reader.iter_metadata())
            complete = True
        else:
            channels, schemas, counts, meta, chunks, (t0, t1) = _scan(f)
            complete = False
    topics = []
    for cid, ch in sorted(channels.items()):
        sc = schemas.get(ch.schema_id)
        topics.append({
            "topic": ch.topic,
            "type": sc.name if sc is not None else "",
            "count": int(counts.get(cid, 0)),
            "encoding": ch.message_encoding,
            "schema_encoding": sc.encoding if sc is not None else "",
            "qos": _qos_summary(ch.metadata.get("offered_qos_profiles", "")),
            "type_hash": ch.metadata.get("topic_type_hash", ""),
        })
    episode, dt = None, None
    for rec in meta:
        if rec.name == "episode":
            try:
                episode = json.loads(rec.metadata.get("metadata", "null"))
                dt = float(rec.metadata["dt"]) if "dt" in rec.metadata else None
            except (ValueError, KeyError):
                episode = None
    return {
        "path": str(path),
        "file_size_bytes": path.stat().st_size,
        "complete": complete,
        "profile": header.profile,
        "library": header.library,
        "message_count": int(sum(counts.values())),
        "start_s": t0 / 1e9,
        "end_s": t1 / 1e9,
        "duration_s": (t1 - t0) / 1e9,
        "chunk_count": chunks,
        "topics": sorted(topics, key=lambda d: d["topic"]),
        "metadata_records": [r.name for r in meta],
        "episode": episode,
        "dt": dt,
    }


def format_inspection(info: Mapping[str, Any]) -> str:
    """Readable multi-line table of :func:`inspect` output."""
    lines = [
        f"file:      {info['path']}  ({info['file_size_bytes'] / 1024:.1f} KiB)",
        f"profile:   {info['profile']}   library: {info['library']}",
        f"messages:  {info['message_count']}   chunks: {info.get('chunk_count')}"
        + ("" if info.get("complete", True)
           else "   INCOMPLETE (no summary; scanned up to the damaged tail)"),
        f"time:      {info['start_s']:.3f} s .. {info['end_s']:.3f} s  "
        f"(duration {info['duration_s']:.3f} s)",
    ]
    if info.get("dt") is not None:
        lines.append(f"dt:        {info['dt']} s")
    rows = [("topic", "type", "count", "qos")] + [
        (t["topic"], t["type"], str(t["count"]), t["qos"]) for t in info["topics"]
    ]
    widths = [max(len(r[c]) for r in rows) for c in range(4)]
    lines.append("")
    for n, r in enumerate(rows):
        lines.append(
            "  ".join([r[0].ljust(widths[0]), r[1].ljust(widths[1]),
                      r[2].rjust(widths[2]), r[3]]).rstrip()
        )
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    ep = info.get("episode")
    if ep:
        lines.append("")
        lines.append("episode metadata:")
        keyw = max(len(str(k)) for k in ep)
        for k, v in ep.items():
            text = json.dumps(v) if not isinstance(v, str) else v
            if len(text) > 100:
                text = text[:97] + "..."
            lines.append(f"  {str(k).ljust(keyw)}  {text}")
    return "\n".join(lines)


def inspect_main(path: str | os.PathLike) -> str:
    """Text printed by ``stl-pi2 inspect FILE.mcap``.

    Raises
    ------
    RecordingError
        If ``path`` does not exist or is not an MCAP file.
    """
    return format_inspection(inspect(path))

"""Reads an offline wandb run back from its ``run-*.wandb`` file (wandb 0.31 has no Python
reader: the file is a LevelDB-style log of ``wandb_internal_pb2.Record`` protobufs after a
7-byte ``:W&B`` header)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from wandb.proto import wandb_internal_pb2 as pb

BLOCK = 32768  # bytes per log block
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def records(path: Path) -> Iterator[pb.Record]:
    data = path.read_bytes()
    assert data[:4] == b":W&B", f"{path} is not a wandb run file"
    pos, buf = 7, b""
    while pos + 7 <= len(data):
        left = BLOCK - pos % BLOCK
        kind = data[pos + 6]
        if left < 7 or kind == 0:  # the rest of the block is padding
            pos += left
            continue
        length = int.from_bytes(data[pos + 4 : pos + 6], "little")
        part = data[pos + 7 : pos + 7 + length]
        pos += 7 + length
        buf = part if kind in (FULL, FIRST) else buf + part
        if kind in (FULL, LAST):
            record = pb.Record()
            record.ParseFromString(buf)
            yield record
            buf = b""


def read_run(run_dir: Path) -> dict[str, Any]:
    """``group``, ``name``, ``config`` and the final top-level ``summary`` of one offline run."""
    (path,) = run_dir.glob("run-*.wandb")
    out: dict[str, Any] = {"config": {}, "summary": {}}
    kinds = []
    for record in records(path):
        kind = record.WhichOneof("record_type")
        kinds.append(kind)
        if kind == "run":
            out.update(group=record.run.run_group, name=record.run.display_name)
            items = record.run.config.update
            out["config"].update({i.key: json.loads(i.value_json) for i in items})
        elif kind == "config":
            out["config"].update({i.key: json.loads(i.value_json) for i in record.config.update})
        elif kind == "summary":
            out["summary"].update(
                {i.key: json.loads(i.value_json) for i in record.summary.update if i.key}
            )
    size = path.stat().st_size
    assert {"run", "exit"} <= set(kinds), f"{path} ({size} bytes) is incomplete: records {kinds}"
    return out

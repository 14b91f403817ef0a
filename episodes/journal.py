"""The batch journal: an append-only JSONL beside `--json`, one line per finished trial, so an interrupted
batch loses only the trials still running and `--resume` continues it.

The first line is the header: `{"journal": "insertkit episode", "version": 1, "batch": {...}}`, where
`batch` is everything that decides the records (policy, seed, pipeline options, grasp noise, faults, and
each trial's name, seed and config digest); the output paths, `--workers` and `--threads` are not in it
(a parallel run equals a serial one). Every other line is one trial: `{"index", "trial", "seed",
"config", "record", "diagnostics"}`, written whole, flushed and fsynced before the next. A torn last line
(the process killed mid-write) is dropped on resume.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from insertkit.atomic import _json_default
from insertkit.board.config import Trial
from insertkit.errors import UsageError

if TYPE_CHECKING:
    from insertkit.episodes.staged_batch import StagedResult

JOURNAL = "insertkit episode"
VERSION = 1


def journal_path(json_path: Path) -> Path:
    """`r.json` -> `r.jsonl`; any other name gets `.jsonl` appended (`r.out` -> `r.out.jsonl`)."""
    name = json_path.name
    return json_path.with_name(name + "l" if name.endswith(".json") else name + ".jsonl")


def trial_digest(trial: Trial) -> str:
    """The trial's config (the engine's YAML shape) hashed: a resumed trial must be the same trial."""
    from insertkit.episodes.runner import trial_document

    text = json.dumps(trial_document(trial), sort_keys=True, default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def batch_trials(trials: Sequence[Trial], seed: int) -> list[list[Any]]:
    """[name, seed, digest] per trial, trial i with seed `seed + i` as the runner gives it."""
    return [[t.name, seed + i, trial_digest(t)] for i, t in enumerate(trials)]


def _normal(obj: Any) -> Any:
    """What `obj` reads back as from JSON (tuples become lists, numpy scalars floats), for comparing."""
    return json.loads(json.dumps(obj, default=_json_default))


def _line(obj: Any) -> str:
    return json.dumps(obj, default=_json_default, separators=(",", ":")) + "\n"


@dataclass
class Journal:
    path: Path
    file: IO[str]

    @classmethod
    def create(cls, path: Path, batch: dict[str, Any]) -> Journal:
        """A new journal (an old one at `path` is replaced: a run without --resume starts over)."""
        try:  # before any trial runs: an unwritable --json place fails here, not after the batch
            path.parent.mkdir(parents=True, exist_ok=True)
            journal = cls(path, path.open("w", encoding="utf-8"))
        except OSError as e:
            raise UsageError(f"--json: cannot write the batch journal {path} ({e.strerror or e})") from None
        journal._write({"journal": JOURNAL, "version": VERSION, "batch": _normal(batch)})
        return journal

    @classmethod
    def resume(cls, path: Path, batch: dict[str, Any]) -> tuple[Journal, list[dict[str, Any]]]:
        """The journal at `path` opened for appending, and its finished trials; UsageError (one line) when
        there is none or another batch (other options or trials) wrote it."""
        if not path.is_file():
            raise UsageError(
                f"--resume: no journal {path} to resume; run without --resume to start the batch"
            )
        entries, good = _read(path)
        header = entries[0] if entries else None
        if not header or header.get("journal") != JOURNAL or header.get("version") != VERSION:
            raise UsageError(f"--resume: {path} is not an insertkit episode journal")
        if header.get("batch") != _normal(batch):
            raise UsageError(
                f"--resume: {path} was written by a different batch (other policy, options, seed or "
                "trials); rerun that command, or drop --resume to start over"
            )
        with path.open("r+b") as f:  # drop a torn last line before appending after it
            f.truncate(good)
        return cls(path, path.open("a", encoding="utf-8")), entries[1:]

    def append(self, entry: dict[str, Any]) -> None:
        self._write(entry)

    def _write(self, obj: Any) -> None:
        self.file.write(_line(obj))
        self.file.flush()
        os.fsync(self.file.fileno())  # a finished trial survives a kill or a power cut from here on

    def close(self) -> None:
        self.file.close()


def _read(path: Path) -> tuple[list[dict[str, Any]], int]:
    """The whole lines that parse, and the byte length they take (a torn or garbled tail is left out)."""
    entries: list[dict[str, Any]] = []
    good = 0
    with path.open("rb") as f:
        for raw in f:
            if not raw.endswith(b"\n"):
                break
            try:
                obj = json.loads(raw)
            except (UnicodeDecodeError, json.JSONDecodeError):
                break
            if not isinstance(obj, dict):
                break
            entries.append(obj)
            good += len(raw)
    return entries, good


def batch_key(
    policy: str,
    seed: int,
    options: dict,
    grasp_noise: bool,
    faults: tuple,
    trial_list: Sequence[Any],
    trial_timeout: float | None = None,
) -> dict:
    """What decides a batch's records (not where they are written, nor --workers: a parallel run equals a
    serial one); a journal is resumed only by the same batch. A `--trial-timeout` is in it only when set
    (journals written before it existed still resume)."""
    key = {
        "policy": policy,
        "seed": seed,
        "options": options,
        "grasp_noise": grasp_noise,
        "faults": [str(f) for f in faults],
        "trials": batch_trials(trial_list, seed),
    }
    if trial_timeout is not None:
        key["trial_timeout_s"] = trial_timeout
    return key


def journal_entry(res: Any, index: int) -> dict[str, Any]:
    """A finished trial's journal line: its record and diagnostics, by trial index."""
    rec = res.record
    return {
        "index": index,
        "trial": rec.trial,
        "seed": rec.seed,
        "record": rec.to_json(),
        "diagnostics": res.diagnostics,
    }


def open_batch_journal(
    json_path: Path, batch: dict, resume: bool, arrays: Path | None
) -> tuple[Journal, dict[int, StagedResult]]:
    """The batch's journal and, with --resume, the results it already holds by trial index (a trial
    whose --arrays file is missing runs again)."""
    import numpy as np

    from insertkit.episodes.record import EpisodeRecord
    from insertkit.episodes.staged_batch import StagedResult

    path = journal_path(json_path)
    if not resume:
        return Journal.create(path, batch), {}
    journal, entries = Journal.resume(path, batch)
    expected = batch["trials"]
    done = {}
    for e in entries:
        i = e.get("index")
        if (
            not (isinstance(i, int) and 0 <= i < len(expected))
            or [e.get("trial"), e.get("seed")] != expected[i][:2]
        ):
            journal.close()
            raise UsageError(f"--resume: {path} holds a trial this batch does not have ({e.get('trial')!r})")
        rec = EpisodeRecord(**e["record"])
        if arrays is not None:
            npz = arrays / f"{rec.trial}.npz"
            if not npz.is_file():
                continue
            with np.load(npz) as z:
                rec.arrays = {k: z[k] for k in z.files}
        done[i] = StagedResult(rec, e.get("diagnostics") or {})
    return journal, done

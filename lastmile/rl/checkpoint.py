"""Checkpoints of a SAC run: the agent, its buffers, the sampler state and the caller's `extra`, written
through a temporary folder, each file checksummed in the step's manifest, and read back from the newest
intact one (a damaged newer one is skipped with a one-line note)."""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import shutil
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from insertkit.atomic import atomic_write, atomic_write_json
from insertkit.lastmile.rl.replay import ReplayBuffer
from insertkit.lastmile.rl.sac import FORMAT, CheckpointError, SACAgent
from insertkit.lastmile.rl.samplers import SymmetricSampler

LATEST = "latest.json"
MANIFEST = "manifest.json"


@dataclass
class Checkpoint:
    path: Path
    buffers: dict[str, ReplayBuffer]
    sampler_state: dict[str, str] | None
    extra: dict[str, Any] = field(default_factory=dict)
    # One line per newer checkpoint that was damaged and skipped (empty when the latest loaded).
    notes: list[str] = field(default_factory=list)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_checkpoint(
    directory: str | os.PathLike[str],
    agent: SACAgent,
    buffers: Mapping[str, ReplayBuffer],
    sampler: SymmetricSampler | None = None,
    extra: Mapping[str, Any] | None = None,
    keep: int = 2,
) -> Path:
    """Write `directory/step-<critic updates>/` (agent.pt, one npz per buffer, state.json, and
    manifest.json with each file's sha256) through a temporary folder renamed into place, then point
    `directory/latest.json` at it (atomically) and prune all but the newest `keep`. An interrupted save
    leaves the previous checkpoint as the latest; a file damaged later is caught by its checksum."""
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    name = f"step-{agent.critic_updates:09d}"
    tmp = root / f".tmp-{name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    buf = io.BytesIO()
    torch.save(agent.state_dict(), buf)
    atomic_write(tmp / "agent.pt", lambda f: f.write(buf.getvalue()))
    for bname, b in buffers.items():
        b.save(tmp / f"{bname}.npz")
    state = {
        "buffers": sorted(buffers),
        "sampler": None if sampler is None else sampler.state_dict(),
        "extra": dict(extra or {}),
    }
    atomic_write_json(tmp / "state.json", state)
    files = ["agent.pt", "state.json", *(f"{b}.npz" for b in sorted(buffers))]
    atomic_write_json(tmp / MANIFEST, {"format": FORMAT, "files": {f: _sha256(tmp / f) for f in files}})
    final = root / name
    if final.exists():  # re-saving the same step (e.g. right after a resume)
        shutil.rmtree(final)
    os.replace(tmp, final)
    atomic_write_json(root / LATEST, {"checkpoint": name})
    steps = sorted(p for p in root.glob("step-*") if p.is_dir())
    for old in steps[: max(0, len(steps) - max(1, keep))]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def checkpoint_damage(path: Path) -> str | None:
    """Why the checkpoint folder `path` cannot be trusted, or None if every file matches its manifest.
    A folder without a manifest (written before checksums) is judged by whether it loads."""
    if not (path / "state.json").is_file():
        return "state.json is missing"
    manifest = path / MANIFEST
    if not manifest.is_file():
        return None
    try:
        files = json.loads(manifest.read_text())["files"]
        items = [(str(k), str(v)) for k, v in files.items()]
    except (ValueError, KeyError, TypeError, AttributeError):  # UnicodeDecodeError is a ValueError
        return f"{MANIFEST} is unreadable"
    for fname, digest in items:
        if not (path / fname).is_file():
            return f"{fname} is missing"
        if _sha256(path / fname) != digest:
            return f"{fname} does not match its sha256 (truncated or damaged)"
    return None


def _candidates(root: Path) -> tuple[list[Path], list[str]]:
    """Checkpoint folders, newest first (the one latest.json names leads), and a note if the pointer is
    unreadable or names a missing folder."""
    steps = sorted((p for p in root.glob("step-*") if p.is_dir()), reverse=True)
    pointer = root / LATEST
    if not pointer.is_file():
        return steps, []
    try:
        named = root / str(json.loads(pointer.read_text())["checkpoint"])
    except (ValueError, KeyError, TypeError):
        return steps, [f"{LATEST} is unreadable (truncated or damaged); using the newest intact checkpoint"]
    if named not in steps:
        return steps, [f"{LATEST} names {named.name}, which is missing; using the newest intact checkpoint"]
    return [named, *(p for p in steps if p != named)], []


def latest_checkpoint(directory: str | os.PathLike[str]) -> Path | None:
    """The newest intact checkpoint (the one `latest.json` names unless it is damaged), or None if the
    directory holds none yet; `CheckpointError` if it holds checkpoints and none is intact."""
    root = Path(directory)
    candidates, _ = _candidates(root)
    if not candidates and not (root / LATEST).is_file():
        return None
    for path in candidates:
        if checkpoint_damage(path) is None:
            return path
    raise _no_intact(root, candidates)


def _no_intact(
    root: Path, candidates: list[Path], reasons: Mapping[Path, str] | None = None
) -> CheckpointError:
    reasons = dict(reasons or {})
    why = "; ".join(f"{p.name}: {reasons.get(p) or checkpoint_damage(p)}" for p in candidates) or "no step-*"
    return CheckpointError(
        f"no intact checkpoint under {root} ({why}); resume from a copy or start a fresh --logdir"
    )


def load_checkpoint(directory: str | os.PathLike[str], agent: SACAgent) -> Checkpoint:
    """Restore `agent` in place from the newest intact checkpoint under `directory` (or from a `step-*`
    folder itself) and return its buffers, the sampler state (for `SymmetricSampler.load_state_dict`),
    `extra`, and a note per damaged newer checkpoint skipped on the way. A checkpoint of an agent with
    another configuration is an error, not damage."""
    path = Path(directory)
    notes: list[str]
    if (path / "state.json").is_file():
        candidates, notes = [path], []
    else:
        if not (path / LATEST).is_file() and not any(path.glob("step-*")):
            raise CheckpointError(f"no checkpoint under {path} (no {LATEST} and no state.json)")
        candidates, notes = _candidates(path)
    reasons: dict[Path, str] = {}
    for cand in candidates:
        damage = checkpoint_damage(cand)
        if damage is None:
            try:  # everything read before the agent changes, so a bad file leaves it untouched
                state = json.loads((cand / "state.json").read_text())
                agent_state = torch.load(cand / "agent.pt", weights_only=True)
                buffers = {name: ReplayBuffer.load(cand / f"{name}.npz") for name in state["buffers"]}
                sampler_state, extra = state["sampler"], state["extra"]
            except (
                OSError,
                ValueError,
                KeyError,
                TypeError,
                RuntimeError,
                EOFError,
                zipfile.BadZipFile,
                pickle.UnpicklingError,
            ) as e:
                damage = f"unreadable ({type(e).__name__})"
        if damage is not None:
            reasons[cand] = damage
            continue
        agent.load_state_dict(agent_state)
        skipped = [
            f"checkpoint {p.name} is damaged ({r}); resumed from {cand.name}" for p, r in reasons.items()
        ]
        return Checkpoint(cand, buffers, sampler_state, extra, notes + skipped)
    raise _no_intact(path, candidates, reasons)

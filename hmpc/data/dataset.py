"""Trial datasets on disk: loading, checks, fingerprints, splits and decision steps.

A dataset is a ``TensorDict`` with batch size ``(N,)``, one entry per trial::

    measurement  (N, T, 13) float32   hmpc.keys.MEASUREMENT, raw units
    force_map    (N, T, 37) float32   hmpc.keys.FORCE_MAP, newtons
    action       (N, T, 4)  float32   hmpc.keys.ACTION
    valid        (N,) bool            hmpc.keys.VALID: trials with False are never used
    participant  (N,) int64           hmpc.keys.PARTICIPANT, optional (splits by participant)
    anthropometry (N, D) float32      optional (splits by body type, ``anthropometry_groups``)

T is a multiple of 20 and the same for every trial. ``action[:, t]`` is applied after
``measurement[:, t]`` is observed (TorchRL convention: ``measurement[:, t + 1]`` is its result)
and is normally held over each block ``t in [20 j, 20 j + 20)``; a block in which it changes
(the exploration guard of :mod:`hmpc.data.guard` took over mid-block) is kept in the trial's
sequence but marked ``HELD = False`` in :func:`decision_steps`, so that G is never taught a
future that the block's first action did not cause. Other keys are ignored. Invalid trials may
hold NaN; valid ones must be finite.

On disk (:func:`load_dataset`) a dataset is a directory of chunks ``chunk_*/`` (sorted by
name), each written with ``td.memmap(path)`` from such a TensorDict of batch ``(n,)``
(``valid``/``participant`` may also be ``(n, 1)``), read back with ``TensorDict.load_memmap``.
A list of such directories is their concatenation, in order (aggregating random and
closed-loop collections, DAgger-style): each directory's participant ids are shifted past the
previous ones', so that ids stay unique and a split by participant keeps each arm's trials in
one split; the first directory's trials keep their ids.

The fixed participants of ``recipes/participants.yaml`` (evaluation and validation arms) are
never training data: :func:`held_out_trials` finds trials on one of them.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from hmpc.config import UserError
from hmpc.envs.dressing.anthropometry import ANTHROPOMETRY_RANGES, Anthropometry
from hmpc.keys import (
    ACTION,
    ACTION_DIM,
    ANTHROPOMETRY,
    FORCE_MAP,
    IS_INIT,
    MEAS_DIM,
    MEASUREMENT,
    N_TAXELS,
    PARTICIPANT,
    STEPS_PER_DECISION,
    VALID,
)

# Targets live under their own keys: the modules write FORCE_MAP/PREDICTED_MEASUREMENTS.
TARGET_MEASUREMENTS = "target_measurements"  # (J, 20, 13) in decision-step data
HELD = "action_held"  # (J, 1) bool in decision-step data: the block's action never changed
# Guarded random collection changes the action inside ~9 % of blocks, MPC-driven collection ~5 %;
# a much larger share is not the guard but a collection bug, and G would silently learn from few.
MAX_SKIPPED_SHARE = 0.2


def load_dataset(path: str | Path | Sequence[str | Path]) -> TensorDict:
    """Concatenate the memory-mapped chunks ``path/chunk_*/`` into one in-memory dataset; a
    list of directories concatenates their datasets (module doc)."""
    if not isinstance(path, (str, Path)):
        return _load_datasets(list(path))
    path = Path(path)
    parts = read_chunks(
        path, (MEASUREMENT, FORCE_MAP, ACTION, VALID), (PARTICIPANT, ANTHROPOMETRY), "hmpc collect"
    )
    for key in (PARTICIPANT, ANTHROPOMETRY):
        if len({key in p.keys() for p in parts}) != 1:
            raise UserError(f"only some chunks in {path} have a {key!r} entry")
    dataset = torch.cat(parts, dim=0)
    try:
        check_dataset(dataset)
    except UserError as err:
        raise UserError(f"{path}: {err}") from None
    return dataset


def read_chunks(
    path: Path, required: Sequence[str], optional: Sequence[str] = (), writer: str = "hmpc collect"
) -> list[TensorDict]:
    """Every trial of each memory-mapped chunk ``path/chunk_*/`` (the collection layout): the
    ``required`` entries and those of ``optional`` a chunk has, in memory, ``valid`` flat;
    :class:`UserError` for a missing, corrupt or partial chunk or unequal trial lengths
    (``writer``: the command that makes such chunks, for the message)."""
    chunks = sorted(p for p in path.glob("chunk_*") if p.is_dir())
    if not chunks:
        raise UserError(f"no dataset at {path}: no chunk_*/ directories (run {writer})")
    parts = []
    for chunk in chunks:
        try:
            td = TensorDict.load_memmap(chunk)
        except Exception as err:  # tensordict raises KeyError/OSError/RuntimeError here
            raise UserError(
                f"chunk {chunk} is corrupt or partial ({err!r}); delete it and "
                f"rerun {writer} to regenerate it"
            ) from err
        for key in required:
            if key not in td.keys():
                raise UserError(f"{chunk} has no {key!r} entry")
        n = td.batch_size[0]
        present = [*required, *(key for key in optional if key in td.keys())]
        trials = {key: td[key].clone() for key in present}
        for key in (VALID, PARTICIPANT):
            if key in trials:
                trials[key] = trials[key].reshape(n)
        parts.append(TensorDict(trials, batch_size=[n]))
    lengths = {p[MEASUREMENT].shape[1] for p in parts}
    if len(lengths) != 1:
        raise UserError(f"chunks in {path} have different trial lengths {sorted(lengths)}")
    return parts


def _load_datasets(paths: list[str | Path]) -> TensorDict:
    if not paths:
        raise UserError("dataset: an empty list of dataset directories")
    if len(set(map(str, paths))) != len(paths):
        raise UserError(f"dataset: a directory is listed twice in {[str(p) for p in paths]}")
    parts = [load_dataset(p) for p in paths]
    lengths = {p[MEASUREMENT].shape[1] for p in parts}
    if len(lengths) != 1:
        raise UserError(f"datasets {[str(p) for p in paths]} have different trial lengths")
    for key in (PARTICIPANT, ANTHROPOMETRY):
        if len({key in p.keys() for p in parts}) != 1:
            raise UserError(f"only some of the datasets {[str(p) for p in paths]} have {key!r}")
    if PARTICIPANT in parts[0].keys():
        offset = None
        for part in parts:
            ids = part[PARTICIPANT]
            if offset is not None:
                part[PARTICIPANT] = ids - ids.min() + offset
            offset = int(part[PARTICIPANT].max()) + 1
    dataset = torch.cat(parts, dim=0)
    check_dataset(dataset)
    return dataset


def held_out_trials(
    dataset: TensorDictBase, participants: Sequence[Anthropometry], tolerance: float = 1e-4
) -> torch.Tensor:
    """(M,) ids of the trials whose arm is one of ``participants`` (every length of
    ``ANTHROPOMETRY_RANGES`` within ``tolerance`` m). Needs the ``anthropometry`` entry.

    Example:
        >>> arm = Anthropometry()
        >>> lengths = torch.tensor([[getattr(arm, k) for k in ANTHROPOMETRY_RANGES]] * 2)
        >>> lengths[1, 0] += 0.002  # 2 mm off: another arm
        >>> data = TensorDict({ANTHROPOMETRY: lengths}, batch_size=[2])
        >>> held_out_trials(data, [arm]).tolist()
        [0]
    """
    if ANTHROPOMETRY not in dataset.keys():
        raise UserError(f"the dataset has no {ANTHROPOMETRY!r} entry: its arms are unknown")
    if not participants:
        return torch.zeros(0, dtype=torch.long)
    listed = torch.tensor(
        [[getattr(p, k) for k in ANTHROPOMETRY_RANGES] for p in participants], dtype=torch.float64
    )
    arms = dataset[ANTHROPOMETRY].to(torch.float64)
    close = ((arms[:, None] - listed[None]).abs() <= tolerance).all(-1).any(-1)
    return close.nonzero().squeeze(1)


def check_dataset(dataset: TensorDictBase) -> None:
    """Raise ``ValueError`` naming the first problem with a trial dataset (see module doc)."""
    if not isinstance(dataset, TensorDictBase) or dataset.batch_dims != 1:
        raise UserError("dataset must be a TensorDict with batch size (N,)")
    n = dataset.batch_size[0]
    for key in (MEASUREMENT, FORCE_MAP, ACTION, VALID):
        if key not in dataset.keys():
            raise UserError(f"dataset is missing {key!r}")
    t = dataset[MEASUREMENT].shape[1] if dataset[MEASUREMENT].ndim == 3 else -1
    for key, dim in ((MEASUREMENT, MEAS_DIM), (FORCE_MAP, N_TAXELS), (ACTION, ACTION_DIM)):
        if tuple(dataset[key].shape) != (n, t, dim):
            raise UserError(f"dataset[{key!r}] must be (N, T, {dim}), got {dataset[key].shape}")
    if t < STEPS_PER_DECISION or t % STEPS_PER_DECISION:
        raise UserError(f"trial length T={t} must be a positive multiple of {STEPS_PER_DECISION}")
    if dataset[VALID].shape != (n,) or dataset[VALID].dtype != torch.bool:
        raise UserError(f"dataset[{VALID!r}] must be a (N,) bool tensor")
    if PARTICIPANT in dataset.keys() and dataset[PARTICIPANT].shape != (n,):
        raise UserError(f"dataset[{PARTICIPANT!r}] must have shape (N,)")
    valid = dataset[VALID]
    if not valid.any():
        raise UserError("dataset has no valid trial")
    for key in (MEASUREMENT, FORCE_MAP, ACTION):
        finite = torch.isfinite(dataset[key][valid]).flatten(1).all(1)
        if not finite.all():
            bad = valid.nonzero().squeeze(1)[~finite][0].item()
            raise UserError(f"valid trial {bad} has NaN/inf in {key!r}")


def dataset_fingerprint(dataset: TensorDictBase) -> str:
    """Content hash of the entries training reads, e.g. ``'blake2b:3f9c...:N=96,T=100'``."""
    digest = hashlib.blake2b(digest_size=16)
    for key in (MEASUREMENT, FORCE_MAP, ACTION, VALID, PARTICIPANT):
        if key not in dataset.keys():
            continue
        tensor = dataset[key].detach().cpu().contiguous()
        digest.update(f"{key}:{tensor.dtype}:{tuple(tensor.shape)}".encode())
        digest.update(tensor.view(-1).view(torch.uint8).numpy())
    n, t = dataset[MEASUREMENT].shape[:2]
    return f"blake2b:{digest.hexdigest()}:N={n},T={t}"


def fingerprint_size(fingerprint: str) -> tuple[int, int] | None:
    """(trials N, steps T) of a :func:`dataset_fingerprint`, or None if it is not one."""
    match = re.fullmatch(r"blake2b:[0-9a-f]+:N=(\d+),T=(\d+)", fingerprint)
    return (int(match.group(1)), int(match.group(2))) if match else None


def split_trials(
    dataset: TensorDictBase,
    val_fraction: float,
    test_fraction: float,
    seed: int,
    by_participant: bool,
    anthropometry_groups: int = 0,
) -> dict[str, torch.Tensor]:
    """Deterministic train/val/test split of the valid trials (sorted dataset indices).

    The units a split draws are trials by default. With ``by_participant`` they are the
    ``participant`` ids, so that every participant's trials land in one split only. With
    ``anthropometry_groups = k > 0`` they are k body types: the trials' anthropometry vectors
    clustered by k-means, so that held-out arms differ from every training arm (our collection
    draws a new arm per trial, which makes a plain participant split equal to the trial split).
    """
    valid = dataset[VALID].nonzero().squeeze(1)
    generator = torch.Generator().manual_seed(seed)
    if by_participant:
        if PARTICIPANT not in dataset.keys():
            raise UserError(f"split.by_participant needs a {PARTICIPANT!r} entry in the dataset")
        owner = dataset[PARTICIPANT][valid].reshape(-1)
        what = "participants"
    elif anthropometry_groups:
        if ANTHROPOMETRY not in dataset.keys():
            raise UserError(
                f"split.anthropometry_groups needs an {ANTHROPOMETRY!r} entry in the dataset"
            )
        owner = body_types(dataset[ANTHROPOMETRY][valid], anthropometry_groups, seed)
        what = "anthropometry groups"
    else:
        owner = torch.arange(len(valid))
        what = "valid trials"
    units = owner.unique()
    order = units[torch.randperm(len(units), generator=generator)]
    n_test = _split_size(test_fraction, len(units))
    n_val = _split_size(val_fraction, len(units))
    if n_test + n_val >= len(units):
        raise UserError(f"{len(units)} {what} are too few for a train/val/test split")
    groups = {"test": order[:n_test], "val": order[n_test : n_test + n_val]}
    groups["train"] = order[n_test + n_val :]
    return {name: valid[torch.isin(owner, g)].sort().values for name, g in groups.items()}


def body_types(
    anthropometry: torch.Tensor, k: int, seed: int, iterations: int = 50
) -> torch.Tensor:
    """k-means cluster (N,) of each trial's anthropometry (N, D), features standardised.

    Deterministic for a seed (k-means++ initialisation from a seeded generator).

    Example:
        >>> arms = torch.cat([torch.zeros(5, 2), torch.ones(5, 2)]) + 0.01 * torch.randn(10, 2)
        >>> labels = body_types(arms, 2, seed=0)
        >>> len(labels[:5].unique()), len(labels[5:].unique()), bool(labels[0] != labels[5])
        (1, 1, True)
    """
    x = anthropometry.to(torch.float64)
    if x.ndim != 2 or len(x) < k:
        raise UserError(f"need (N >= {k}, D) anthropometry vectors, got {tuple(x.shape)}")
    x = (x - x.mean(0)) / x.std(0).clamp_min(1e-12)
    generator = torch.Generator().manual_seed(seed)
    centres = x[torch.randint(len(x), (1,), generator=generator)]
    while len(centres) < k:
        d2 = torch.cdist(x, centres).amin(1).square()
        pick = torch.multinomial(d2 / d2.sum(), 1, generator=generator)
        centres = torch.cat([centres, x[pick]])
    for _ in range(iterations):
        labels = torch.cdist(x, centres).argmin(1)
        for j in range(k):
            if (labels == j).any():
                centres[j] = x[labels == j].mean(0)
    return torch.cdist(x, centres).argmin(1)


def _split_size(fraction: float, n: int) -> int:
    return 0 if fraction == 0 else max(1, round(fraction * n))


def held_blocks(action: torch.Tensor, horizon: int = STEPS_PER_DECISION) -> torch.Tensor:
    """(N, T // horizon) bool: the action (N, T, 4) stayed constant over each block
    ``[horizon j, horizon j + horizon)`` (False where the exploration guard took over)."""
    n, t = action.shape[:2]
    blocks = action[:, : t - t % horizon].reshape(n, t // horizon, horizon, -1)
    return (blocks == blocks[:, :, :1]).flatten(2).all(2)


def check_skipped_share(steps: TensorDictBase, limit: float, what: str) -> float:
    """Share of decision blocks in ``steps`` (from :func:`decision_steps`) whose action changed
    mid-block, so that G's loss and metrics skip them; raises when it is above ``limit``."""
    share = 1.0 - steps[HELD].float().mean().item() if steps.numel() else 0.0
    if share > limit:
        raise UserError(
            f"{what}: the action changed inside {share:.1%} of the decision blocks (limit "
            f"{limit:.0%}); the exploration guard alone changes ~10 %, so the data's actions "
            "are not held over blocks (check the collection)"
        )
    return share


def decision_steps(dataset: TensorDictBase, horizon: int = STEPS_PER_DECISION) -> TensorDict:
    """Decision-step sequences ``(N, J)`` with J = T / horizon - 1 (see module doc).

    Entries: ``MEASUREMENT`` x_{20j}, ``ACTION`` a_{20j}, ``TARGET_MEASUREMENTS``
    x_{20j+1..20j+20}, ``IS_INIT`` and ``HELD`` (False where the action changed inside the
    block: its target is not the result of ``ACTION``, and losses and metrics skip it).
    """
    measurement, action = dataset[MEASUREMENT], dataset[ACTION]
    n, t = measurement.shape[:2]
    j = t // horizon - 1
    if t % horizon or j < 1:
        raise UserError(f"trial length T={t} must be a multiple of {horizon} and >= {2 * horizon}")
    held = held_blocks(action, horizon)[:, :j, None]
    is_init = torch.zeros(n, j, 1, dtype=torch.bool)
    is_init[:, 0] = True
    return TensorDict(
        {
            MEASUREMENT: measurement[:, : j * horizon : horizon],
            ACTION: action[:, : j * horizon : horizon],
            TARGET_MEASUREMENTS: measurement[:, 1 : 1 + j * horizon].reshape(
                n, j, horizon, MEAS_DIM
            ),
            IS_INIT: is_init,
            HELD: held,
        },
        batch_size=[n, j],
    )

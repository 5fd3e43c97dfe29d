"""Stage ``tokens``: encode every scene once with the frozen world model into the token store."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from walt.stages.keys import Reads, keyed
from walt.stages.registry import StageContext, register_stage
from walt.stages.store import StageEntry, StageStore, hold_lock, lock_is_held, secondary_rank
from walt.stages.world_model import ensure_bev, privileged, world_model_entry
from walt.utils.config import ConfigError, plain

log = logging.getLogger(__name__)
SPLITS = ("train", "val", "test")
LOCK = ".walt-cache.lock"  # in an external store: held while walt-cache writes it


TOKENS_READS = Reads(("tokens",))  # dtype, pool, shard_rows (batch_size and rebuild are not keyed)


def tokens_entry(store_root: str, cfg: DictConfig) -> StageEntry:
    key = keyed(cfg, TOKENS_READS)
    return StageStore(store_root).entry("tokens", key, {"world_model": world_model_entry(store_root, cfg).hash})


def _embedded_tokens(cfg: DictConfig) -> bool:
    """The embedded world model rasterises the embedded world's maps: on other logs it has no tokens."""
    return cfg.world_model.kind != "external" and OmegaConf.select(cfg, "world.kind") == "embedded"


def token_store_path(cfg: DictConfig) -> str | None:
    """Where this run's tokens are: the embedded world model's store entry, an external store, or
    ``None`` (NAVSIM logs without ``world_model=external``: the stages that need tokens say so)."""
    if cfg.world_model.kind == "external":
        return str(cfg.world_model.store)
    return str(tokens_entry(cfg.paths.store, cfg).path) if _embedded_tokens(cfg) else None


def token_store_hash(cfg: DictConfig) -> str | None:
    if cfg.world_model.kind == "external":
        return cfg.world_model.get("config_hash")
    return world_model_entry(cfg.paths.store, cfg).hash if _embedded_tokens(cfg) else None


def token_inputs(cfg: DictConfig, splits: tuple[str, ...]) -> dict[str, str]:
    """What identifies the world-model tokens a stage reads for the scenes of ``splits``, for its key:
    the embedded world model's token entry (named by its world model and the store options), or, for
    an external store, the world model's config hash and ``TokenStore.content_digest`` of the rows
    these scenes read. A store rebuilt with other tokens is never paired with entries trained on the
    old one; a store extended with other scenes (a new test split) or moved to another folder is."""
    if cfg.world_model.kind == "external":
        return {
            "world_model": str(OmegaConf.select(cfg, "data.token_store_hash")),
            "content": external_token_digest(cfg, splits),
        }
    return {"tokens": tokens_entry(cfg.paths.store, cfg).hash}


def external_token_digest(cfg: DictConfig, splits: tuple[str, ...]) -> str:
    """``TokenStore.content_digest`` of the external store's rows of every scene of ``splits`` (those
    configured); a scene the store lacks is the data module's named error."""
    from walt.data.token_store import MANIFEST
    from walt.utils.hashing import config_hash

    root = Path(str(cfg.world_model.store))
    names = tuple(n for n in splits if OmegaConf.select(cfg, f"data.splits.{n}", default=None) is not None)
    data = OmegaConf.to_container(cfg.data, resolve=True)
    data["splits"] = {n: data["splits"][n] for n in names}
    manifest = root / MANIFEST
    stamp = (manifest.stat().st_mtime_ns, manifest.stat().st_size) if manifest.is_file() else None
    expected = OmegaConf.select(cfg, "data.token_store_hash")
    return _digest(str(root), expected, stamp, config_hash(data), names, cfg)


_DIGESTS: dict[tuple, str] = {}  # per process: the stages of one run ask for the same digest several times


def _digest(root: str, expected: str | None, stamp, data_key: str, names: tuple[str, ...], cfg: DictConfig) -> str:
    from hydra.utils import instantiate

    from walt.data.dataset import token_rows
    from walt.data.token_store import TokenStore
    from walt.stages.data import only_splits

    key = (root, expected, stamp, data_key, names)
    if key not in _DIGESTS:
        store = TokenStore(root, expected)
        datamodule = instantiate(
            cfg.data, splits=only_splits(cfg, *names), token_store=None, token_store_hash=None, progress=False
        )
        tokens, rows = [], []
        for name, split in datamodule.build_splits().items():
            split_tokens = split.index.tokens
            rows.append(token_rows(store, split_tokens, name))
            tokens += split_tokens.tolist()
        _DIGESTS[key] = store.content_digest(np.concatenate(rows) if rows else np.zeros(0, np.int64), tokens)
    return _DIGESTS[key]


def encode_splits(
    encoder: torch.nn.Module, bev_dir: Path, out: Path, cfg: DictConfig, name: str, config_hash: str
) -> None:
    """Encode every split's rasters in scene-index order; resumes after the last complete shard."""
    from walt.data.token_store_writer import TokenStoreWriter
    from walt.world_model.bev_cache import BevArrays

    t = cfg.tokens
    mcfg = encoder.cfg
    writer = TokenStoreWriter(
        out,
        name=name,
        config_hash=config_hash,
        token_shape=(mcfg.tokens, mcfg.d_model),
        grid=(mcfg.grid, mcfg.grid),
        pool=t.pool,
        dtype=t.dtype,
        shard_rows=t.shard_rows,
    )
    arrays = {split: BevArrays(bev_dir, split) for split in SPLITS if (bev_dir / f"{split}_history.npy").is_file()}
    total = sum(len(a) for a in arrays.values())
    layers = privileged(cfg)
    bar = tqdm(
        total=total,
        initial=writer.rows_done,
        desc="encoding scenes",
        unit="scene",
        disable=not cfg.world_model.get("progress", True),
    )
    offset = 0
    with torch.inference_mode():
        for split, a in arrays.items():
            writer.mark_split(split, offset, offset + len(a))
            start = max(writer.rows_done - offset, 0)
            for lo in range(start, len(a), int(t.batch_size)):
                hi = min(lo + int(t.batch_size), len(a))
                bev = torch.from_numpy(a.inputs(slice(lo, hi), layers))
                writer.append(a.tokens[lo:hi], encoder(bev).float().numpy())
                bar.update(hi - lo)
            offset += len(a)
    bar.close()
    writer.close(list(arrays))


def encode_external(cfg: DictConfig) -> dict[str, Any]:
    """Encode every scene of every configured split, in index order, with ``world_model.encoder`` into
    the store ``world_model.store``: only the scenes it does not hold yet (an interrupted run resumes,
    a new split extends the store), then the store is verified and every split checked against it."""
    w = cfg.world_model
    if not w.get("config_hash"):
        raise ConfigError(
            "world_model.config_hash is not set: name the checkpoint the tokens come from (any string, "
            "e.g. world_model.config_hash=mymodel-ckpt-3); every run then checks the store carries it"
        )
    root = Path(str(w.store))
    if secondary_rank():  # a DDP rank started by its launcher: rank 0 encodes, the others only read
        splits = [n for n, spec in cfg.data.splits.items() if spec is not None]
        _wait_for_rank0(root, splits, str(w.config_hash))
        return {"path": str(root), "world_model": str(w.config_hash)}
    root.mkdir(parents=True, exist_ok=True)
    with hold_lock(root / LOCK, root):  # one writer at a time: encoding, extending, repairing
        return _encode_external_locked(cfg, root)


def _encode_external_locked(cfg: DictConfig, root: Path) -> dict[str, Any]:
    from hydra.utils import instantiate

    from walt.data.dataset import token_rows
    from walt.data.token_store import MANIFEST, TokenStore, TokenStoreDamaged, TokenStoreError
    from walt.data.token_store_writer import TokenStoreWriter, clear_store, repair_store, stored_tokens
    from walt.world_model.external import as_token_array, encoder_inputs, load_encoder

    w, t = cfg.world_model, cfg.tokens
    recorded = _recorded(root)
    if str(recorded.get("config_hash", w.config_hash)) != str(w.config_hash):  # another model's: never replaced
        raise TokenStoreError(
            f"{root / MANIFEST}: tokens of world model {recorded.get('name')} with config hash "
            f"{recorded['config_hash']}, not {w.config_hash}: give another world_model.store"
        )
    old_splits = recorded.get("splits", [])
    if bool(t.get("rebuild")):
        clear_store(root)
        old_splits = []
        log.warning("%s: tokens.rebuild (walt-cache --force): every scene is encoded again", root)
    elif (root / MANIFEST).is_file():
        try:
            TokenStore(root, str(w.config_hash))
        except TokenStoreDamaged as e:
            kept = repair_store(root)
            log.warning("%s; repairing it: the %d rows before the damage are kept, the rest encoded again", e, kept)
    datamodule = instantiate(cfg.data, token_store=None, token_store_hash=None)
    datamodule.setup()
    done = set(stored_tokens(root))
    todo = {
        n: np.flatnonzero([tok not in done for tok in d.index.tokens.tolist()]) for n, d in datamodule.datasets.items()
    }
    total = sum(len(r) for r in todo.values())
    if total:
        encoder = load_encoder(str(w.encoder), plain(w.get("encoder_args")))
        bar = tqdm(
            total=total, desc=f"encoding scenes with {w.encoder}", unit="scene", disable=not w.get("progress", True)
        )
        writer = None
        with torch.inference_mode():
            for split, rows in todo.items():
                dataset = datamodule.dataset(split)
                for lo in range(0, len(rows), int(t.batch_size)):
                    chunk = rows[lo : lo + int(t.batch_size)]
                    batch = encoder_inputs(dataset, chunk)
                    values = as_token_array(encoder(batch), len(chunk), str(w.encoder))
                    if writer is None:
                        writer = TokenStoreWriter(
                            root,
                            name=str(w.name),
                            config_hash=str(w.config_hash),
                            token_shape=values.shape[1:],
                            grid=list(w.grid) if w.get("grid") else None,
                            pool=t.pool,
                            dtype=t.dtype,
                            shard_rows=t.shard_rows,
                        )
                    writer.append(batch["scene_token"], values)
                    bar.update(len(values))
        bar.close()
    if total or not (root / MANIFEST).is_file():  # new rows, or a repair that kept every row: a new manifest
        writer = writer if total else TokenStoreWriter.reopen(root)
        writer.close(sorted(set(old_splits) | set(datamodule.datasets)))
    store = TokenStore(root, str(w.config_hash))  # checks the manifest and every new shard's sha256
    for split, dataset in datamodule.datasets.items():  # every scene of every split is in the store
        token_rows(store, dataset.index.tokens, split)
    scenes = {n: len(d) for n, d in datamodule.datasets.items()}
    log.info(
        "token store %s: %d scenes x %s %s (%d encoded now; %s)",
        root,
        len(store),
        store.token_shape,
        store.manifest["dtype"],
        total,
        ", ".join(f"{n} {k}" for n, k in scenes.items()),
    )
    return {
        "path": str(root),
        "world_model": str(w.config_hash),
        "rows": len(store),
        "encoded": int(total),
        "scenes": scenes,
        "token_shape": list(store.token_shape),
    }


def _repair_or_rebuild(entry: StageEntry, world_model_hash: str, rebuild: bool) -> None:
    """With ``rebuild``, clear the entry's store (complete or under construction); otherwise a complete
    entry that fails its checks on opening goes back under construction, repaired: its intact shards
    are kept, so the encoding that follows resumes after them. Both under the entry's lock. (A store
    under construction with a damaged shard is repaired by its writer.)"""
    from walt.data.token_store import TokenStore, TokenStoreDamaged
    from walt.data.token_store_writer import clear_store, repair_store

    if rebuild:
        log.warning("%s: tokens.rebuild (walt-cache --force): every scene is encoded again", entry.path)
        entry.reopen(clear_store)
        return
    if not entry.is_complete():
        return
    try:
        TokenStore(entry.path, world_model_hash)
        return
    except TokenStoreDamaged as e:
        damage = str(e)

    def repair(work: Path) -> None:
        kept = repair_store(work)
        log.warning("%s; repairing it: the %d rows before the damage are kept, the rest encoded again", damage, kept)

    entry.reopen(repair)


def _wait_for_rank0(root: Path, splits: list[str], config_hash: str, poll: float = 1.0) -> None:
    """On a DDP rank other than 0: wait until the store's manifest carries ``config_hash`` and every
    configured split, and no one holds its lock (rank 0 encodes, extends or repairs it under the lock)."""
    log.info("%s: rank 0 encodes the tokens; this rank waits for splits %s", root, ", ".join(splits))
    while True:
        recorded = _recorded(root)
        covered = str(recorded.get("config_hash")) == config_hash and set(splits) <= set(recorded.get("splits", []))
        if covered and not lock_is_held(root / LOCK):
            return
        time.sleep(poll)


def _recorded(root: Path) -> dict[str, Any]:
    """What a store's manifest records of its world model and splits (``{}`` where it is missing or
    unreadable): the splits are kept when the store is extended or repaired."""
    try:
        m = json.loads((root / "manifest.json").read_text())
        return {**m["world_model"], "splits": list(m["splits"])}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _applies(cfg: DictConfig) -> bool:
    kind = OmegaConf.select(cfg, "world_model.kind")
    if kind == "embedded":
        return OmegaConf.select(cfg, "world.kind") == "embedded"
    return kind == "external" and bool(OmegaConf.select(cfg, "world_model.encoder"))


@register_stage(
    "tokens",
    help="encode every scene with the frozen world model (or world_model.encoder) into the token store (walt-cache)",
    after=("world_model",),
    applies=_applies,
    reads=lambda cfg: TOKENS_READS,
)
def run_tokens(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    from walt.data.token_store import TokenStore
    from walt.world_model.model import load_encoder

    if cfg.world_model.kind == "external":
        if not OmegaConf.select(cfg, "world_model.encoder"):
            raise ConfigError(
                "world_model=external has no world_model.encoder to encode with: give one "
                "(world_model.encoder=package.module:function) or bring a finished store (docs/world.md)"
            )
        return encode_external(cfg)
    bev_dir = ensure_bev(cfg, ctx)
    wm = world_model_entry(cfg.paths.store, cfg)
    if not wm.is_complete():
        raise FileNotFoundError(f"world model {wm.hash} is not trained yet: run walt-train stage=world_model first")
    entry = tokens_entry(cfg.paths.store, cfg)
    if not secondary_rank():  # a DDP rank started by its launcher never changes the store
        _repair_or_rebuild(entry, wm.hash, bool(cfg.tokens.get("rebuild")))
    if not entry.is_complete():
        encoder = load_encoder(wm.export)
        entry.ensure(lambda work: encode_splits(encoder, bev_dir, work, cfg, str(cfg.world_model.name), wm.hash))
    store = TokenStore(entry.path, wm.hash)
    size = sum((entry.path / s["file"]).stat().st_size for s in store.manifest["shards"])
    log.info(
        "token store %s: %d scenes x %s %s (%.1f MB)",
        entry.path,
        len(store),
        store.token_shape,
        store.manifest["dtype"],
        size / 1e6,
    )
    return {
        "path": str(entry.path),
        "hash": entry.hash,
        "rows": len(store),
        "token_shape": list(store.token_shape),
        "bytes": int(size),
        "world_model": wm.hash,
    }

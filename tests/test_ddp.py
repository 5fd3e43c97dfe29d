"""Two CPU ranks under Lightning DDP see the global batches and keyed draws of one rank."""

import json
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

from walt.data import WaltDataModule
from walt.data.sampler import GlobalPermutationSampler
from walt.tasks.callbacks import DestroyProcessGroupAtExit
from walt.utils.keyed_random import KeyedRandom

SEED = 3


class Recorder(L.LightningModule):
    """Gathers every global batch's scene_idx and keyed noise; rank 0 writes them out."""

    def __init__(self, out: str):
        super().__init__()
        self.out = out
        self.weight = torch.nn.Parameter(torch.zeros(1))
        self.noise = KeyedRandom(SEED, "flow_noise")
        self.seen: list = []

    def training_step(self, batch, batch_idx):
        ids = batch["scene_idx"]
        draws = self.noise.normal(self.current_epoch, ids, (2,))
        all_ids = self.all_gather(ids).reshape(-1)
        all_draws = self.all_gather(draws).reshape(-1, 2)
        self.seen.append({"epoch": self.current_epoch, "ids": all_ids.tolist(), "draws": all_draws.tolist()})
        return (self.weight**2).sum() + 0.0 * batch["trajectory"].sum()

    def on_train_end(self):
        if self.global_rank == 0:
            Path(self.out).write_text(json.dumps({"world": self.trainer.world_size, "seen": self.seen}))

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


@pytest.mark.slow
def test_ddp_global_batches_equal_single_process(split_specs, tmp_path, monkeypatch):
    from lightning.fabric.plugins.environments.lightning import find_free_network_port

    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    monkeypatch.setenv("MASTER_PORT", str(find_free_network_port()))  # a fresh port per run
    specs = {"train": split_specs["train"]}
    dm = WaltDataModule(specs, index_dir=str(tmp_path / "idx"), batch_size=8, seed=SEED, progress=False)
    out = tmp_path / "seen.json"
    trainer = L.Trainer(
        accelerator="cpu",
        devices=2,
        strategy="ddp_spawn",
        max_epochs=2,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=tmp_path,
        callbacks=[DestroyProcessGroupAtExit()],
    )
    trainer.fit(Recorder(str(out)), dm)
    record = json.loads(out.read_text())
    assert record["world"] == 2

    dm.setup()
    single = GlobalPermutationSampler(dm.datasets["train"], 8, num_replicas=1, rank=0, seed=SEED)
    expected = np.concatenate([single.global_batches(epoch)[:, 0, :] for epoch in (0, 1)])
    got = np.array([s["ids"] for s in record["seen"]])
    np.testing.assert_array_equal(got, expected)
    noise = KeyedRandom(SEED, "flow_noise")
    for step in record["seen"]:
        want = noise.normal(step["epoch"], torch.tensor(step["ids"]), (2,))
        torch.testing.assert_close(torch.tensor(step["draws"]), want, rtol=0, atol=0)

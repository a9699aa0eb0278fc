"""Training: the generator with or without the discriminator, resumable, on CPU or CUDA.

Read top to bottom: the set-up, one step, validation, the resumable state, the log, the
loop. What a run is set by is :mod:`sst_core.train_config`; the batches it draws,
:mod:`sst_core.batch_source`; the losses, :mod:`sst_core.losses`; a warm start,
:mod:`sst_core.warm_start`; several processes (``torchrun --nproc_per_node N``, gloo on
the CPU, NCCL on CUDA), :mod:`sst_core.distributed`. A run keeps one resumable state,
``RUN/last.pt``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import torch
from tqdm import tqdm

from sst_core import distributed
from sst_core.batch_source import BatchSource, posing_bodies
from sst_core.checkpoint import build_deposer, read_checkpoint, read_deposer, save_checkpoint
from sst_core.corpus import SPLITS, Corpus, Triplets
from sst_core.errors import InputError
from sst_core.generators import build_generator
from sst_core.losses import discriminator_loss, generator_losses, npt_losses
from sst_core.metrics import hausdorff_batch, rmse, rmse_canonical
from sst_core.model import PRESETS, Discriminator
from sst_core.plots import plot_curves
from sst_core.predict import predict
from sst_core.train_config import TrainConfig, learning_rate
from sst_core.transfer import deposer_run
from sst_core.warm_start import warm_start


class Trainer:
    """Owns the models, optimisers, RNG states and the run folder.

    Parameters
    ----------
    config : TrainConfig
        The run; checked first (:meth:`TrainConfig.check`).
    """

    def __init__(self, config: TrainConfig):
        config.check()
        self.config = config
        if config.threads:
            torch.set_num_threads(config.threads)
        self.processes = distributed.start(config.device)
        self.rank, self.device = self.processes.rank, self.processes.device
        self.out = Path(config.out)
        self.corpus = Corpus(config.corpus)
        torch.manual_seed(config.seed)
        self.model_config = dataclasses.replace(
            PRESETS[config.preset],
            normals=config.normals,
            base_rotations=config.base_rotations,
            context=config.context,
            foreign_channel=config.foreign_channel,
            base_stretch=config.base_stretch,
        )
        self.generator = build_generator(config.method, self.model_config)
        if config.init:
            warm_start(self.generator, config.init)
        self.generator = self.generator.to(self.device)
        self.discriminator = Discriminator(self.model_config).to(self.device)
        self.g_opt = torch.optim.Adam(self.generator.parameters(), lr=config.lr, betas=(0.9, 0.99))
        self.d_opt = torch.optim.Adam(
            self.discriminator.parameters(), lr=config.d_lr, betas=(0.5, 0.99)
        )
        self.g = distributed.parallel(self.generator, self.processes)
        self.d = distributed.parallel(self.discriminator, self.processes)
        self.torch_rng = torch.Generator().manual_seed(config.seed * 1000 + self.rank)
        reads_base = self.generator.reads_base
        if config.task == "depose" and not reads_base:
            raise ValueError(
                f"the de-posing task trains a base-reading model (sst_residual), "
                f"not {config.method!r}"
            )
        if config.deposer:
            if not (reads_base and config.task == "transfer"):
                raise ValueError("a de-poser (--deposer) serves a base-reading model's transfer")
            inner = read_deposer(config.deposer, self.corpus.config.topology)
            # on the CPU, where the batches are drawn; anny's reference body, as ours
            self.generator.attach_deposer(build_deposer(inner, self.generator.reference))
        self.batches = BatchSource(
            config, self.corpus, self.generator, self.device, self.rank, self.torch_rng
        )
        self._gather_buffers = None  # the last gather_objects tensors: see there
        self.step = 0
        self.elapsed_s = 0.0  # training wall time over every session of the run
        self.metrics = {}
        self.writer = None

    # -- one step -----------------------------------------------------------------------
    def train_step(self) -> dict:
        """Draw a batch, update G (and D); returns the loss terms as floats."""
        cfg = self.config
        for group in self.g_opt.param_groups:
            group["lr"] = learning_rate(cfg, self.step, self.elapsed_s)
        batch = self.batches.next()
        autocast = torch.autocast(
            "cuda", dtype=torch.bfloat16, enabled=cfg.amp and self.device.type == "cuda"
        )
        with autocast:
            pred = self.g(batch.pose, batch.identity)
            if cfg.loss == "npt":
                terms = npt_losses(pred.float(), batch)
            else:
                fake_logits = self.d(pred) if cfg.discriminator else None
                terms = generator_losses(
                    pred.float(), batch, fake_logits, cfg.weights, cfg.dist_vertices,
                    self.torch_rng,
                )  # fmt: skip
        self.g_opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        self.g_opt.step()
        if cfg.discriminator and cfg.loss != "npt":
            with autocast:
                real = self.d(batch.gt)
                fake = self.d(pred.detach())
                terms["disc"] = discriminator_loss(real.float(), fake.float())
            self.d_opt.zero_grad(set_to_none=True)
            terms["disc"].backward()
            self.d_opt.step()
        self.step += 1
        return {k: float(v.detach()) for k, v in terms.items()}

    # -- validation ---------------------------------------------------------------------
    @torch.no_grad()
    def validate(self) -> dict:
        """RMSE and Hausdorff (metres) on each split's first evaluation triplets."""
        self.batches.settle()  # the model's caches are the batch thread's too
        self.generator.eval()
        count, report = self.config.val_triplets, {}
        if self.config.task == "depose":
            deposing = self.batches.deposing
            t = deposing(self.corpus.eval_triplets("val_posed_identity", count))
            report["depose_posed_identity"] = self._depose_report(t, ramp=True)
            for split in ("val_unseen_motion", "val_random_pose"):
                t = deposing(posing_bodies(self.corpus.eval_triplets(split, count)))
                report["depose_" + split[4:]] = self._depose_report(t, ramp=False)
            self.generator.train()
            return report
        for split in SPLITS:
            t = self.corpus.eval_triplets(split, count)
            if self.batches.true_rests:  # not seconds-long fits of each pose
                self.generator.keep_deposed(t.pose, self.corpus.neutral(t.source))
            preds, _ = predict(self.generator, t, 4, self.device, self.corpus.faces)
            report[split] = {
                "rmse_m": float(rmse(preds, t.gt).mean()),
                "hausdorff_m": float(hausdorff_batch(preds, t.gt).mean()),
                "copy_rmse_m": float(rmse(t.pose, t.gt).mean()),
            }
        self.generator.train()
        return report

    def _depose_report(self, t: Triplets, ramp: bool) -> dict:
        """The de-posing of ``t``'s identities against their neutral meshes, as inference does.

        ``ramp``: as an identity is de-posed (:meth:`BaseResidual.depose
        <sst_core.residual.BaseResidual.depose>`); otherwise fully, as a ``learnt`` base
        de-poses a pose. ``copy_rmse_m`` is the rotation transfer's own error.
        """
        faces = self.corpus.faces
        learnt = deposer_run(self.generator)
        ring = self.generator.depose(t.identity, faces, ramp=ramp, learnt=learnt)
        deposed = dataclasses.replace(t, identity=ring)  # de-posed already: read as neutral
        preds, _ = predict(self.generator, deposed, 4, self.device, faces, neutral=True)
        return {
            "rmse_m": float(rmse_canonical(preds, t.gt).mean()),
            "hausdorff_m": float(hausdorff_batch(preds, t.gt).mean()),
            "copy_rmse_m": float(rmse_canonical(ring, t.gt).mean()),
        }

    # -- the resumable state ------------------------------------------------------------
    def _rng_states(self) -> list:
        state = {"torch": self.torch_rng.get_state(), **self.batches.state()}
        if self.processes.world == 1:
            return [state]
        gathered, self._gather_buffers = distributed.gather_objects(state, self.processes.world)
        return gathered

    def save(self) -> None:
        """Write ``last.pt`` in the run folder atomically (rank 0), with every rank's RNG state."""
        states = self._rng_states()
        if self.rank != 0:
            return
        save_checkpoint(
            self.out / "last.pt",
            {
                "method": self.config.method,
                "model_config": self.model_config.to_dict(),
                "train_config": self.config.to_dict(),
                "topology": self.corpus.config.topology,
                "n_vertices": self.corpus.n_vertices,
                "step": self.step,
                "elapsed_s": self.elapsed_s,
                "corpus": {
                    "seed": self.corpus.config.seed,
                    "digest": self.corpus.manifest["digest"],
                },
                "metrics": self.metrics,
                "generator": self.generator.state_dict(),
                "discriminator": self.discriminator.state_dict(),
                "g_opt": self.g_opt.state_dict(),
                "d_opt": self.d_opt.state_dict(),
                "rng": states,
            },
        )

    def resume(self) -> bool:
        """Load ``last.pt`` if present; returns whether it did."""
        path = self.out / "last.pt"
        if not path.exists():
            return False
        data = read_checkpoint(path)
        if "g_opt" not in data:
            raise InputError(path, "kept without its optimiser (sst-train --keep-state, a "
                             "finished stage): it cannot train further")  # fmt: skip
        self.generator.load_state_dict(data["generator"])
        self.discriminator.load_state_dict(data["discriminator"])
        self.g_opt.load_state_dict(data["g_opt"])
        self.d_opt.load_state_dict(data["d_opt"])
        self.step = int(data["step"])
        self.elapsed_s = float(data.get("elapsed_s", 0.0))
        self.metrics = data.get("metrics", {})
        state = data["rng"][self.rank]
        self.torch_rng.set_state(state["torch"])
        self.batches.load_state(state)
        return True

    # -- logging --------------------------------------------------------------------------
    def log(self, record: dict) -> None:
        """Append to ``log.jsonl``; mirror scalars to TensorBoard when installed."""
        if self.rank != 0:
            return
        with open(self.out / "log.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        if self.writer is not None:
            for key, value in record.items():
                if isinstance(value, (int, float)) and key != "step":
                    self.writer.add_scalar(key, value, record["step"])
                elif isinstance(value, dict):
                    for split, numbers in value.items():
                        for name, number in numbers.items():
                            self.writer.add_scalar(f"{key}/{split}/{name}", number, record["step"])

    def _open_log(self) -> None:
        """Drop log lines past the resumed step, so a resumed run's log has no repeats."""
        path = self.out / "log.jsonl"
        if self.rank != 0:
            return
        if path.exists():
            lines = [
                ln
                for ln in path.read_text().splitlines()
                if ln and json.loads(ln)["step"] <= self.step
            ]
            path.write_text("".join(ln + "\n" for ln in lines))
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.out / "tensorboard"))
        except ImportError:
            self.writer = None

    # -- the loop -------------------------------------------------------------------------
    def fit(self, resume: bool = False, progress: bool = True) -> dict:
        """Train to ``config.steps`` (or its budget); returns the last validation metrics."""
        self.out.mkdir(parents=True, exist_ok=True)
        if resume:
            self.resume()
        self._open_log()
        bar = tqdm(
            total=self.config.steps,
            initial=self.step,
            desc="sst-train",
            disable=not progress or self.rank != 0,
        )
        try:
            self._loop(bar)
        except KeyboardInterrupt:
            if self.processes.world == 1:  # keep every finished step; resume goes on here
                self.save()
            raise
        finally:
            bar.close()
        return self.metrics

    def close(self, synchronise: bool = True) -> None:
        """Stop the batch thread and destroy the process group this trainer opened.

        ``synchronise`` waits for every rank first (:func:`sst_core.distributed.stop`).
        """
        self.batches.close()
        # the wrappers' reducers go while the group still lives (distributed.stop)
        self.g, self.d = self.generator, self.discriminator
        distributed.stop(self.processes, synchronise)
        self._gather_buffers = None

    def _out_of_time(self) -> bool:
        return bool(self.config.minutes) and self.elapsed_s >= 60.0 * self.config.minutes

    def _loop(self, bar) -> None:
        cfg = self.config
        start, before = time.perf_counter(), self.elapsed_s
        while self.step < cfg.steps and not self._out_of_time():
            terms = self.train_step()
            self.elapsed_s = before + time.perf_counter() - start
            end = self.step == cfg.steps or self._out_of_time()
            bar.update(1)
            if self.step % cfg.log_every == 0:
                bar.set_postfix(
                    rec_cm2=f"{terms['rec']:.3g}",
                    lr=f"{learning_rate(cfg, self.step, self.elapsed_s):.2g}",
                )
                self.log({"step": self.step, "time_s": self.elapsed_s, **terms})
            if self.step % cfg.val_every == 0 or end:
                if self.rank == 0:
                    self.metrics = {"step": self.step, **self.validate()}
                    self.log(
                        {
                            "step": self.step,
                            "time_s": self.elapsed_s,
                            "val": {k: v for k, v in self.metrics.items() if k != "step"},
                        }
                    )
                    plot_curves(self.out / "log.jsonl", self.out / "curves.png")
            if self.step % cfg.ckpt_every == 0 or end:
                self.save()


def train(config: TrainConfig, resume: bool = False, progress: bool = True) -> dict:
    """Run (or resume) a training run; returns its last validation metrics."""
    trainer = Trainer(config)
    try:
        metrics = trainer.fit(resume=resume, progress=progress)
    except BaseException:
        trainer.close(synchronise=False)
        raise
    trainer.close()
    return metrics

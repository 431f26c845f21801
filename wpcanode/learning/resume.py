"""The resumable state of a training run (``wpcanode train``): after every epoch the epoch loop's
whole state (weights, best weights, AdamW moments, the batch sampler's generator, the early-stopping
bookkeeping, the metrics so far) goes to ``.OUT.resume/`` beside the output, as safetensors + JSON
(no pickle), written atomically. A run killed (kill -9, a lost node, torchrun's restart of a failed
rank) continues from the last finished epoch with the same losses as an uninterrupted run; the state
is removed once the output directory is complete."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from ..core.config import ConfigError
from ..core.fileio import as_json, atomic_write, resume_path, sha256_file, write_json
from ..core.schema import SHA256, TABLE, check_fields, exactly, integer, list_of, number

META = "state.json"  # names the tensor file of the same epoch: the pair is replaced as one
ROW = {"epoch": integer(0), "horizon": integer(0), "lr": number(0), "train_loss": number(),
       "val_loss": number(), "epoch_time_s": number(0)}  # fmt: skip


class ResumeState:
    """A training run's saved state, read back as untrusted input (``restore``): every field typed,
    the epoch history consistent with the run's config (epochs in order, each at the curriculum's
    horizon and learning rate, no more than the run has), the early-stopping bookkeeping equal to
    what the history implies, the tensor file the one of that epoch with its hash, every tensor of
    the model's and optimiser's names and shapes and finite. Any mismatch: one line naming the
    field, and that removing the state starts the run again."""

    def __init__(self, out: str | Path, fingerprint: dict):
        self.path = resume_path(out)
        self.fingerprint = as_json(fingerprint)
        self.damaged = f"; the state is damaged or was edited: remove {self.path} to start again"

    def exists(self) -> bool:
        return (self.path / META).exists()

    def epochs_done(self) -> int | None:
        try:
            return len(json.loads((self.path / META).read_text())["history"])
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def _error(self, text: str) -> ConfigError:
        return ConfigError(f"{self.path / META}: {text}{self.damaged}")

    def restore(self, model, step, rng: torch.Generator, cfg, phase: int) -> dict | None:
        """Load the saved state into ``model``, the optimiser ``step`` and the sampler ``rng``, and
        return the bookkeeping (best, best_state, since_best, history, stopped); None: no state."""
        if not self.exists():
            return None
        try:
            meta = json.loads((self.path / META).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise self._error(f"not valid JSON ({err})") from None
        if not isinstance(meta, dict) or meta.get("fingerprint") != self.fingerprint:
            raise ConfigError(f"{self.path}: the saved state is of another training run (data, config or phase)")
        where = str(self.path / META)
        check_fields(meta, {"history": list_of(TABLE)}, where, ConfigError, self.damaged)
        history = meta["history"]
        self._check_history(history, cfg, phase)
        best, since_best, stopped, has_best = self._bookkeeping(history, cfg, phase)
        check_fields(meta, {
            "tensors": exactly(f"state-{len(history)}.safetensors"),
            "tensors_sha256": SHA256,
            "param_groups": list_of(TABLE),
            "optimizer_state": list_of(integer(0)),
            "has_best": exactly(has_best),
            "best": exactly(None) if best is None else (lambda v: number()[0](v) and v == best, repr(best)),
            "since_best": exactly(since_best),
            "stopped": exactly(stopped),
        }, where, ConfigError, " (what the history implies)" + self.damaged)  # fmt: skip
        tensors = self._tensors(meta)

        def part(prefix: str) -> dict:
            return {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}

        own = model.state_dict()
        for prefix, present in (("model.", True), ("best.", has_best)):
            saved = part(prefix)
            if present or saved:
                self._check_tensors(prefix, saved, {k: v.shape for k, v in own.items()})
        state = self._optimizer_state(meta, part("opt."), step)
        groups = step.state_dict()["param_groups"]
        hyper = lambda gs: as_json([{k: v for k, v in g.items() if k not in ("lr", "capturable")} for g in gs])  # noqa: E731
        if hyper(meta["param_groups"]) != hyper(groups):
            raise self._error("param_groups differ from this run's optimiser (hyperparameters or parameters)")
        model.load_state_dict(part("model."))
        step.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
        try:
            rng.set_state(tensors["rng"])
        except (KeyError, RuntimeError, TypeError) as err:
            raise self._error(f"rng is not a generator state of this torch ({str(err).splitlines()[0]})") from None
        return {
            "best_state": part("best.") if has_best else None,
            "best": math.inf if best is None else best,
            "since_best": since_best,
            "history": history,
            "stopped": stopped,
        }

    def _check_history(self, history: list, cfg, phase: int) -> None:
        if len(history) > cfg.epochs:
            raise self._error(f"history holds {len(history)} epochs; expected at most the run's {cfg.epochs}")
        for i, row in enumerate(history):
            check_fields(row, {**ROW, "phase": exactly(phase)}, f"{self.path / META}: history[{i}]", ConfigError,
                         self.damaged)  # fmt: skip
            want = {"epoch": i, "horizon": cfg.horizon(i) if phase == 1 else 0,
                    "lr": cfg.lr_at(i, cfg.batches_per_epoch)}  # fmt: skip
            for key, value in want.items():
                if row[key] != value:
                    raise self._error(f"history[{i}].{key} = {row[key]!r}; expected {value!r} (epoch {i} of this run)")

    @staticmethod
    def _bookkeeping(history: list, cfg, phase: int) -> tuple:
        """best, since_best, stopped and has_best as the epoch loop derives them from the history."""
        best, since_best, stopped = None, 0, False
        for row in history:
            final_stage = phase == 2 or row["horizon"] == cfg.final_horizon
            if final_stage and (best is None or row["val_loss"] < best):
                best, since_best = row["val_loss"], 0
            elif final_stage:
                since_best += 1
            stopped = final_stage and since_best >= cfg.patience
        return best, since_best, stopped, best is not None

    def _tensors(self, meta: dict) -> dict:
        path = self.path / meta["tensors"]
        if path.is_symlink() or not path.is_file():
            raise self._error(f"{meta['tensors']} is missing or not a regular file")
        if sha256_file(path) != meta["tensors_sha256"]:
            raise self._error(f"{meta['tensors']} changed since it was written (sha256)")
        try:
            return load_file(str(path))
        except (SafetensorError, OSError, ValueError) as err:
            raise self._error(f"{meta['tensors']} is not a readable safetensors file ({err})") from None

    def _check_tensors(self, prefix: str, saved: dict, shapes: dict) -> None:
        if set(saved) != set(shapes):
            odd = sorted(set(saved) ^ set(shapes))[:3]
            raise self._error(f"the {prefix[:-1]} tensors differ from this run's model ({', '.join(odd)} ...)")
        for name, t in saved.items():
            bad = int((~torch.isfinite(t)).sum()) if t.is_floating_point() else 0
            if t.shape != shapes[name] or bad:
                raise self._error(
                    f"{prefix}{name} is {list(t.shape)} with {bad} non-finite values; "
                    f"expected {list(shapes[name])}, finite"
                )

    def _optimizer_state(self, meta: dict, saved: dict, step) -> dict:
        params = step.params
        if len(set(meta["optimizer_state"])) != len(meta["optimizer_state"]) or any(
            i >= len(params) for i in meta["optimizer_state"]
        ):
            raise self._error(
                f"optimizer_state = {meta['optimizer_state'][:8]}; expected indices of the {len(params)} parameters"
            )
        state = {i: {} for i in meta["optimizer_state"]}
        for key, value in saved.items():
            i, _, name = key.partition(".")
            if not i.isdigit() or int(i) not in state:
                raise self._error(f"opt.{key}: a tensor of no listed parameter")
            shape = () if name == "step" else params[int(i)].shape
            if value.shape != shape or not bool(torch.isfinite(value).all()):
                raise self._error(f"opt.{key} is {list(value.shape)}; expected {list(shape)}, finite")
            state[int(i)][name] = value
        return state

    def save(self, s: dict) -> None:
        def cpu(t):
            return t.detach().to("cpu").clone().contiguous()

        tensors = {f"model.{k}": cpu(v) for k, v in s["model"].items()}
        tensors |= {f"best.{k}": cpu(v) for k, v in (s["best_state"] or {}).items()}
        opt = s["optimizer"]
        tensors |= {f"opt.{i}.{name}": cpu(v) for i, entry in opt["state"].items() for name, v in entry.items()}
        tensors["rng"] = cpu(s["rng"])
        self.path.mkdir(parents=True, exist_ok=True)
        name = f"state-{len(s['history'])}.safetensors"
        atomic_write(self.path / name, lambda p: save_file(tensors, str(p)))
        meta = {
            "fingerprint": self.fingerprint,
            "tensors": name,
            "tensors_sha256": sha256_file(self.path / name),
            "param_groups": opt["param_groups"],
            "optimizer_state": sorted(opt["state"]),
            "has_best": s["best_state"] is not None,
            "best": None if s["best"] == math.inf else s["best"],
            **{k: s[k] for k in ("since_best", "history", "stopped")},
        }
        write_json(self.path / META, meta)  # after the tensors: state.json always names a complete file
        for old in self.path.glob("state-*.safetensors"):
            if old.name != name:
                old.unlink()

    def remove(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)

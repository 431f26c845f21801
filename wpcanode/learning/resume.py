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

from safetensors.torch import load_file, save_file

from ..core.config import ConfigError
from ..core.fileio import as_json, atomic_write, resume_path, write_json

META = "state.json"  # names the tensor file of the same epoch: the pair is replaced as one


class ResumeState:
    def __init__(self, out: str | Path, fingerprint: dict):
        self.path = resume_path(out)
        self.fingerprint = as_json(fingerprint)

    def exists(self) -> bool:
        return (self.path / META).exists()

    def epochs_done(self) -> int:
        return len(json.loads((self.path / META).read_text())["history"])

    def load(self) -> dict | None:
        if not self.exists():
            return None
        meta = json.loads((self.path / META).read_text())
        if meta.get("fingerprint") != self.fingerprint:
            raise ConfigError(f"{self.path}: the saved state is of another training run (data, config or phase)")
        tensors = load_file(str(self.path / meta["tensors"]))

        def part(prefix: str) -> dict:
            return {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}

        state = {int(i): {} for i in meta["optimizer_state"]}
        for key, value in part("opt.").items():
            i, name = key.split(".", 1)
            state[int(i)][name] = value
        return {
            "model": part("model."),
            "best_state": part("best.") if meta["has_best"] else None,
            "optimizer": {"state": state, "param_groups": meta["param_groups"]},
            "rng": tensors["rng"],
            "best": math.inf if meta["best"] is None else meta["best"],
            "since_best": meta["since_best"],
            "history": meta["history"],
            "stopped": meta["stopped"],
        }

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
            "param_groups": opt["param_groups"],
            "optimizer_state": sorted(opt["state"]),
            "has_best": s["best_state"] is not None,
            **{k: s[k] for k in ("best", "since_best", "history", "stopped")},
        }
        write_json(self.path / META, meta)  # after the tensors: state.json always names a complete file
        for old in self.path.glob("state-*.safetensors"):
            if old.name != name:
                old.unlink()

    def remove(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)

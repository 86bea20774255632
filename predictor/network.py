"""The policy anticipation network (LSTM encoder, softmax over the six policies) and its checkpoints."""

from __future__ import annotations

import math
import pickle
import zipfile
from pathlib import Path

import numpy as np
import torch
from torch import nn

from predictor.base import N_POLICIES
from predictor.features import CONTEXT_FEATURES, KINEMATIC_FEATURES, N_CONTEXT, N_KIN, window_features

POLICY_KIND = "trajpred.policy_net"
CHECKPOINT_VERSION = 1


class PolicyNet(nn.Module):
    """LSTM encoder over `window_features` rows -> linear -> log-softmax over the six policies.

    Inputs are normalised by per-feature mean/std buffers fitted on the training set (stored in the
    checkpoint). For the lowest latency at batch 1, run with `torch.set_num_threads(1)` (see
    PLATFORM.md); larger batches gain from more threads.
    """

    def __init__(self, in_dim: int, hidden: int = 64, layers: int = 2, t_obs: int = 40, use_context: bool = False,
                 dropout: float = 0.0):
        super().__init__()
        want = N_KIN + (N_CONTEXT if use_context else 0)
        if in_dim != want:
            raise ValueError(f"PolicyNet in_dim = {in_dim}; expected {want} (use_context={use_context})")
        for name, val in (("hidden", hidden), ("layers", layers), ("t_obs", t_obs)):
            if int(val) != val or val < 1:
                raise ValueError(f"PolicyNet {name} = {val!r}; expected a positive integer")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"PolicyNet dropout = {dropout!r}; expected a number in [0, 1)")
        self.config = {"in_dim": in_dim, "hidden": hidden, "layers": layers, "t_obs": t_obs,
                       "use_context": bool(use_context), "dropout": float(dropout)}
        self.lstm = nn.LSTM(in_dim, hidden, num_layers=layers, batch_first=True, dropout=dropout if layers > 1 else 0.0)
        self.drop = nn.Dropout(dropout)
        self.head = nn.Linear(hidden, N_POLICIES)
        self.register_buffer("feat_mean", torch.zeros(in_dim))
        self.register_buffer("feat_std", torch.ones(in_dim))

    def set_normalisation(self, features: np.ndarray) -> None:
        """Fit the input mean/std on (N, T, F) training features."""
        flat = torch.as_tensor(features.reshape(-1, features.shape[-1]), dtype=torch.float32)
        self.feat_mean.copy_(flat.mean(0))
        self.feat_std.copy_(flat.std(0).clamp_min(1e-3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, F) features -> (B, 6) log-probabilities."""
        out, _ = self.lstm((x - self.feat_mean) / self.feat_std)
        return torch.log_softmax(self.head(self.drop(out[:, -1])), dim=-1)

    def features(self, histories: np.ndarray, contexts: np.ndarray | None = None) -> np.ndarray:
        """(B, T, 4) world-frame histories (+ (B, C) contexts) -> (B, T', F) network inputs, T' <= t_obs."""
        h = np.asarray(histories, dtype=np.float64)
        if h.ndim != 3 or h.shape[-1] != 4:
            raise ValueError(f"histories have shape {h.shape}; expected (B, T, 4) rows (x, y, yaw, v)")
        h = h[:, -self.config["t_obs"] :]
        if self.config["use_context"]:
            if contexts is None or np.shape(contexts) != (len(h), N_CONTEXT):
                raise ValueError(f"contexts shape {np.shape(contexts)}; this network needs ({len(h)}, {N_CONTEXT})")
            return window_features(h, contexts)
        return window_features(h)

    def predict_proba(self, histories: np.ndarray, contexts: np.ndarray | None = None) -> np.ndarray:
        """Policy probabilities (B, 6) of a batch of histories (B, T, 4); NaN inputs raise ValueError.

        Histories longer than the trained `t_obs` use their last `t_obs` rows; shorter ones run as given.
        """
        x = torch.from_numpy(self.features(histories, contexts))
        with torch.inference_mode():
            if self.training:
                return torch.exp(self(x)).double().numpy()
            # `forward` in eval mode (dropout is the identity) without the module-call overhead: the same ops
            out, _ = self.lstm((x - self.feat_mean) / self.feat_std)
            logits = nn.functional.linear(out[:, -1], self.head.weight, self.head.bias)
            return torch.exp(torch.log_softmax(logits, dim=-1)).double().numpy()

    def checkpoint(self, extra: dict | None = None) -> dict:
        """A plain dict (tensors, ints, floats, strings, lists) for `torch.save`; `extra` adds metrics."""
        return make_checkpoint(POLICY_KIND, self, dict(self.config, feature_names=feature_names(self.config["use_context"])),
                               extra)


def feature_names(use_context: bool) -> list[str]:
    """Names of the network's input columns."""
    return list(KINEMATIC_FEATURES) + (list(CONTEXT_FEATURES) if use_context else [])


def make_checkpoint(kind: str, model: nn.Module, config: dict, extra: dict | None = None) -> dict:
    """The checkpoint layout shared by the policy network and the RNN baseline."""
    return {"kind": kind, "version": CHECKPOINT_VERSION, "config": dict(config),
            "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
            "extra": dict(extra or {})}


def read_checkpoint(path: str | Path) -> dict:
    """torch.load(weights_only=True) a checkpoint file; ValueError naming the file when it is unreadable."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint {p} does not exist")
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise ValueError(f"checkpoint {p}: corrupt or not a torch checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(ckpt, dict):
        raise ValueError(f"checkpoint {p}: holds a {type(ckpt).__name__}; expected a dict")
    return ckpt


def check_config(ckpt: dict, kind: str, fields: dict[str, type], source: str) -> dict:
    """Check a checkpoint's kind, version and typed config fields; returns the config."""
    if ckpt.get("kind") != kind:
        raise ValueError(f"checkpoint {source}: field 'kind' = {ckpt.get('kind')!r}; expected {kind!r}")
    if ckpt.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"checkpoint {source}: field 'version' = {ckpt.get('version')!r}; expected {CHECKPOINT_VERSION}")
    cfg = ckpt.get("config")
    if not isinstance(cfg, dict):
        raise ValueError(f"checkpoint {source}: field 'config' missing or not a dict")
    for name, typ in fields.items():
        if not isinstance(cfg.get(name), typ) or isinstance(cfg.get(name), bool) != (typ is bool):
            raise ValueError(f"checkpoint {source}: config field {name!r} = {cfg.get(name)!r}; expected {typ.__name__}")
    if not isinstance(ckpt.get("state_dict"), dict):
        raise ValueError(f"checkpoint {source}: field 'state_dict' missing or not a dict")
    return cfg


def load_state(model: nn.Module, state: dict, source: str) -> None:
    """Copy `state` into `model`, naming the first missing, unexpected or mis-shaped tensor."""
    own = model.state_dict()
    for k in own:
        if k not in state:
            raise ValueError(f"checkpoint {source}: state_dict lacks tensor {k!r}")
        if not isinstance(state[k], torch.Tensor) or tuple(state[k].shape) != tuple(own[k].shape):
            got = tuple(state[k].shape) if isinstance(state[k], torch.Tensor) else type(state[k]).__name__
            raise ValueError(f"checkpoint {source}: state_dict[{k!r}] has shape {got}; expected {tuple(own[k].shape)}")
    extra = sorted(set(state) - set(own))
    if extra:
        raise ValueError(f"checkpoint {source}: unexpected state_dict tensors {extra}")
    model.load_state_dict(state)


def policy_net_from_checkpoint(ckpt: dict, source: str = "<dict>") -> PolicyNet:
    """Rebuild a PolicyNet (eval mode) from a checkpoint dict; ValueError names the source and the field."""
    cfg = check_config(ckpt, POLICY_KIND, {"in_dim": int, "hidden": int, "layers": int, "t_obs": int,
                                           "use_context": bool}, source)
    dropout = cfg.get("dropout", 0.0)  # absent in the first checkpoints: no dropout
    if not isinstance(dropout, float):
        raise ValueError(f"checkpoint {source}: config field 'dropout' = {dropout!r}; expected float")
    try:
        net = PolicyNet(cfg["in_dim"], cfg["hidden"], cfg["layers"], cfg["t_obs"], cfg["use_context"], dropout)
    except ValueError as exc:
        raise ValueError(f"checkpoint {source}: config {exc}") from None
    load_state(net, ckpt["state_dict"], source)
    read_max_speed(cfg, net, source)
    return net.eval()


def read_max_speed(cfg: dict, net: nn.Module, source: str) -> None:
    """Copy a checkpoint's optional `max_speed` (the fastest speed of its training windows [m/s], written by
    `trajpred train` since highway-speed data) into `net.config`; ValueError names the source if it is bad."""
    if "max_speed" in cfg:
        v = cfg["max_speed"]
        if not (isinstance(v, float) and math.isfinite(v) and v > 0):
            raise ValueError(f"checkpoint {source}: config field 'max_speed' = {v!r}; expected a float > 0 [m/s]")
        net.config["max_speed"] = v


def load_policy_net(path: str | Path) -> PolicyNet:
    """Load a policy network checkpoint file written by `trajpred train policy`."""
    return policy_net_from_checkpoint(read_checkpoint(path), str(path))

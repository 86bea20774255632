"""The one registry of prediction methods by name: ours and its ablations, the RNN and the model-free baselines.

`build_predictors(methods, policy_net, rnn)` turns names into `Predictor` objects, loading each checkpoint
once. Both `trajpred reproduce` and `trajpred evaluate-real` build their rows here, so a name means the
same predictor everywhere.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Sequence
from pathlib import Path

from predictor.base import PredictContext, Prediction, Predictor
from predictor.ours import ABLATIONS

MAIN_METHODS = ("ours", "poly", "rnn", "cv", "ctrv", "lane_cv")  # the paper's three and three extra baselines
NO_RESIDUAL = "ours_no_residual"  # ours without its online along-path residual correction (`predictor.residual`)
ABLATION_METHODS = tuple(m for m in ABLATIONS if m != "ours")  # ours with one part switched off
BASELINE_METHODS = ("cv", "ctrv", "poly", "lane_cv")  # model-free: no checkpoint
METHODS = MAIN_METHODS + ABLATION_METHODS + (NO_RESIDUAL,)
_NEEDS_NET = tuple(m for m in ABLATIONS if m != "ours_no_policy") + (NO_RESIDUAL,)

TRAIN_POLICY_CMD = "trajpred train policy --data DIR --out FILE"
TRAIN_RNN_CMD = "trajpred train rnn --data DIR --out FILE"


def _need(path: str | os.PathLike | None, what: str, cmd: str) -> str:
    if path is None or not Path(path).exists():
        raise FileNotFoundError(f"{what} checkpoint {None if path is None else str(path)!r} not found; "
                                f"make it with `{cmd}`")
    return str(path)


FITTED_PARAMS = Path(__file__).resolve().parents[1] / "assets" / "ours_params.json"


def load_fitted(path: str | os.PathLike | None = FITTED_PARAMS) -> dict:
    """The fitted weights and driver model of `trajpred fit-weights` as constructor keywords ({} without a file).

    Raises:
        ValueError: a file that is not the fit's JSON (naming the file, the field and what was expected).
    """
    import json

    from predictor.longitudinal import DriverModel
    from predictor.optimizer import OptimizerParams

    if path is None or not Path(path).is_file():
        return {}
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        out = {"params": OptimizerParams(weights=dict(data["weights"])), "driver": DriverModel(**data["driver"])}
        for name, zero_ok in (("policy_temperature", False), ("anchor_tau_s", False), ("lane_change_scale", True),
                              ("yield_scale", True)):
            if name in data:
                v = float(data[name])
                if not (math.isfinite(v) and (v >= 0 if zero_ok else v > 0)):
                    raise ValueError(f"{name} = {v!r}, expected {'>=' if zero_ok else '>'} 0")
                out[name] = v
        return out
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: fitted parameters unreadable ({exc}); expected the JSON of `trajpred fit-weights`"
                         ) from None


def build_predictors(methods: Sequence[str], policy_net: str | os.PathLike | None = None,
                     rnn: str | os.PathLike | None = None, fitted: str | os.PathLike | None = FITTED_PARAMS,
                     residual: bool = False) -> list[Predictor]:
    """The predictor objects called `methods`, in that order, from the given checkpoints.

    Args:
        methods: names from `METHODS`.
        policy_net: policy-network checkpoint (needed by "ours" and every ablation but "ours_no_policy").
        rnn: RNN encoder-decoder checkpoint (needed by "rnn").
        fitted: the fitted weights / driver model (JSON) for ours and its ablations ("ours_handset" never
            uses them), or None for the hand-set values.

    With `residual`, ours and each of its ablations run with the online along-path residual correction
    (`predictor.residual.ResidualCorrected`; one object per method, its statistics restart on each scene), as
    `trajpred evaluate-real` builds them; "ours_no_residual" is always ours without it. Without it (the
    observer's online predictor: `reproduce`, `drive`), ours is the plain two-level predictor.

    Raises:
        FileNotFoundError: when a needed checkpoint is missing (naming it and the command that makes it).
        ValueError: for an unknown method name.
    """
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method {unknown[0]!r}; expected one of {METHODS}")
    from predictor.ours import OursPredictor

    net = None
    if any(m in _NEEDS_NET for m in methods):
        from predictor.network import load_policy_net

        net = load_policy_net(_need(policy_net, "policy network", TRAIN_POLICY_CMD))
    out: list[Predictor] = []
    from predictor.residual import ResidualCorrected

    fit = load_fitted(fitted) if any(m in (*ABLATIONS, NO_RESIDUAL) and m != "ours_handset" for m in methods) else {}
    for m in methods:
        if m == NO_RESIDUAL:
            out.append(Renamed(OursPredictor.variant("ours", policy_net=net, **fit), NO_RESIDUAL))
        elif m in ABLATIONS:
            ours = OursPredictor.variant(m, policy_net=net, **({} if m == "ours_handset" else fit))
            out.append(ResidualCorrected(ours) if residual else ours)
        elif m == "rnn":
            from predictor.rnn import RNNPredictor

            out.append(RNNPredictor(_need(rnn, "RNN baseline", TRAIN_RNN_CMD)))
        else:
            from predictor.baselines import BASELINES

            out.append(BASELINES[m]())
    return out


def available_methods(rnn: str | os.PathLike | None = None, policy_net: str | os.PathLike | None = None,
                      ours: bool = False) -> list[str]:
    """The rows of a real-traffic evaluation: cv, ctrv, poly; "rnn" with its checkpoint; "ours" and
    "ours_no_residual" with a policy network, else "ours_no_policy" (the FORWARD policy only) when `ours` is set."""
    names = list(BASELINE_METHODS)
    if rnn is not None:
        names.append("rnn")
    if policy_net is not None:
        names += ["ours", NO_RESIDUAL]
    elif ours:
        names.append("ours_no_policy")
    return names


class Renamed:
    """A predictor under another name (e.g. the fine-tuned network's "ours_finetuned" row)."""

    def __init__(self, inner: Predictor, name: str):
        self.inner, self.name = inner, name

    def predict(self, history, horizon: int, ctx: PredictContext) -> Prediction:
        """The inner prediction, its method renamed."""
        return dataclasses.replace(self.inner.predict(history, horizon, ctx), method=self.name)

    def predict_many(self, histories: list, horizon: int, ctxs: list) -> list[Prediction]:
        """The inner predictions of one frame (batched where the inner method is), renamed."""
        return [dataclasses.replace(p, method=self.name) for p in self.inner.predict_many(histories, horizon, ctxs)]


class EveryNth:
    """A predictor that runs only on frames divisible by `stride` and returns no predictions otherwise.

    The online predictor pairs the returned list with the vehicles (zip), so an empty list means no
    prediction of this method at that frame. Used for the methods that are only scored (baselines and
    ablations in the random towns); "ours" runs every frame since its previous round feeds the
    moving-obstacle term of the next.
    """

    def __init__(self, inner: Predictor, stride: int) -> None:
        self.inner, self.stride, self.name = inner, int(stride), inner.name

    def predict_many(self, histories: list, horizon: int, ctxs: list) -> list[Prediction]:
        """The inner predictions on a scored frame, else []."""
        if not ctxs or ctxs[0].frame % self.stride:
            return []
        return self.inner.predict_many(histories, horizon, ctxs)

    def predict(self, history, horizon: int, ctx: PredictContext) -> Prediction:
        """The Predictor protocol (always predicts)."""
        return self.inner.predict(history, horizon, ctx)

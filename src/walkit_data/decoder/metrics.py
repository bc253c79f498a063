"""Offline and online metrics of the decoder, as the reference study defines them (docs/design.md).

Pure numpy: label and prediction arrays in, numbers out. Conventions where a formula divides by
zero are stated beside each function and repeated in metrics.json (`ONLINE_NOTES`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from walkit_data.contracts import CLASS_NAMES, NO_LABEL

N_CLASSES: Final = len(CLASS_NAMES)
IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

ONLINE_NOTES: Final = (
    "IA and IP pool the one-vs-rest counts of all 4 classes (docs/design.md). wIA and cIP are "
    "computed per class with that class's w = negatives/positives seen so far, then averaged over "
    "the classes seen so far (at least one frame labelled with them); while a seen class has no "
    "negatives yet (w = 0, only at the start of a trial) its wIA falls back to TP/P and its cIP to "
    "TP/(TP+FP); a precision with nothing predicted is 0. A trial's figure is the mean of the "
    "metric over its time steps (one per prediction, every 66.7 ms); unlabelled frames (-1) are "
    "left out. Metrics use the post-processed predictions unless marked raw."
)


def _as_labels(values: npt.ArrayLike, name: str) -> IntArray:
    array = np.asarray(values, dtype=np.int64)
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {array.shape}")
    return array


def confusion_matrix(
    y_true: npt.ArrayLike, y_pred: npt.ArrayLike, n_classes: int = N_CLASSES
) -> IntArray:
    """Count (true, predicted) pairs.

    Args:
        y_true: true class ids.
        y_pred: predicted class ids, same length.
        n_classes: the number of classes.

    Returns:
        n_classes × n_classes int64, rows the true class, columns the predicted one.

    Raises:
        ValueError: lengths differ or an id is outside 0..n_classes-1.
    """
    true = _as_labels(y_true, "y_true")
    pred = _as_labels(y_pred, "y_pred")
    if true.shape != pred.shape:
        raise ValueError(f"y_true has {true.size} entries, y_pred {pred.size}")
    for name, array in (("y_true", true), ("y_pred", pred)):
        if array.size and (array.min() < 0 or array.max() >= n_classes):
            raise ValueError(f"{name} holds ids outside 0..{n_classes - 1}")
    flat = np.bincount(true * n_classes + pred, minlength=n_classes * n_classes)
    return flat.reshape(n_classes, n_classes).astype(np.int64)


def _ratio(num: float, den: float) -> float:
    # A precision with nothing predicted (or a recall of an absent class) counts as 0.
    return float(num / den) if den > 0 else 0.0


def offline_metrics(
    y_true: npt.ArrayLike, y_pred: npt.ArrayLike, n_classes: int = N_CLASSES
) -> dict[str, Any]:
    """Macro accuracy, precision, recall and F1 from one-vs-rest counts (docs/design.md).

    Macro F1 is the harmonic mean of macro precision and macro recall, as the study defines it
    (not the mean of per-class F1). A class never predicted has precision 0.

    Args:
        y_true: true class ids.
        y_pred: predicted class ids.
        n_classes: the number of classes (4).

    Returns:
        A JSON-ready dict: accuracy, precision, recall, f1, error_rate (fraction of inputs wrong),
        n, confusion (list of rows) and per_class {name: {tp, fp, fn, tn, precision, recall}}.
    """
    cm = confusion_matrix(y_true, y_pred, n_classes)
    total = int(cm.sum())
    tp = np.diag(cm).astype(np.float64)
    fp = cm.sum(axis=0) - tp
    fn = cm.sum(axis=1) - tp
    tn = total - tp - fp - fn
    accuracy = float(np.mean((tp + tn) / total)) if total else 0.0
    precisions = [_ratio(tp[i], tp[i] + fp[i]) for i in range(n_classes)]
    recalls = [_ratio(tp[i], tp[i] + fn[i]) for i in range(n_classes)]
    precision = float(np.mean(precisions))
    recall = float(np.mean(recalls))
    f1 = _ratio(2 * precision * recall, precision + recall)
    names = CLASS_NAMES if n_classes == len(CLASS_NAMES) else tuple(map(str, range(n_classes)))
    return {
        "accuracy": accuracy,
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "error_rate": _ratio(total - tp.sum(), total),
        "n": total,
        "confusion": cm.tolist(),
        "per_class": {
            names[i]: {
                "tp": int(tp[i]),
                "fp": int(fp[i]),
                "fn": int(fn[i]),
                "tn": int(tn[i]),
                "precision": precisions[i],
                "recall": recalls[i],
            }
            for i in range(n_classes)
        },
    }


def focus_scores(heatmap: npt.ArrayLike, mask: npt.ArrayLike) -> tuple[float, float]:
    """Mean Dice and Mean IoU of a grad-CAM heatmap against a binary human mask (n = 2 classes).

    The heatmap (values in [0, 1]) is compared softly, as in the study: foreground counts
    TP = Σ h·m, FP = Σ h·(1−m), FN = Σ (1−h)·m, and background the same with 1−h and 1−m.
    A class absent from both mask and heatmap scores 1 (nothing to miss).

    Args:
        heatmap: H×W floats in [0, 1].
        mask: H×W, nonzero = human.

    Returns:
        (mean Dice, mean IoU), each the mean over background and foreground.

    Raises:
        ValueError: shapes differ.
    """
    h = np.clip(np.asarray(heatmap, dtype=np.float64), 0.0, 1.0)
    m = (np.asarray(mask) > 0).astype(np.float64)
    if h.shape != m.shape:
        raise ValueError(f"heatmap shape {h.shape} differs from mask shape {m.shape}")
    dices: list[float] = []
    ious: list[float] = []
    for pred, true in ((h, m), (1.0 - h, 1.0 - m)):
        tp = float(np.sum(pred * true))
        fp = float(np.sum(pred * (1.0 - true)))
        fn = float(np.sum((1.0 - pred) * true))
        if tp + fp + fn == 0:
            dices.append(1.0)
            ious.append(1.0)
            continue
        dices.append(2 * tp / ((tp + fp) + (tp + fn)))
        ious.append(tp / (tp + fp + fn))
    return float(np.mean(dices)), float(np.mean(ious))


@dataclass(frozen=True)
class OnlineSeries:
    """Online metrics at every time step t = 1..T of one trial (fractions, not percent)."""

    ia: FloatArray
    wia: FloatArray
    ip: FloatArray
    cip: FloatArray

    def averages(self) -> dict[str, float]:
        """The trial's figures: each metric averaged over its time steps."""
        if self.ia.size == 0:
            return {
                "ia": float("nan"),
                "wia": float("nan"),
                "ip": float("nan"),
                "cip": float("nan"),
            }
        return {
            "ia": float(np.mean(self.ia)),
            "wia": float(np.mean(self.wia)),
            "ip": float(np.mean(self.ip)),
            "cip": float(np.mean(self.cip)),
        }


def online_metrics(
    labels: npt.ArrayLike, predictions: npt.ArrayLike, n_classes: int = N_CLASSES
) -> OnlineSeries:
    """IA, wIA, IP and cIP over the time steps seen so far (docs/design.md; see ONLINE_NOTES).

    Args:
        labels: true class id per time step (-1 steps are dropped first).
        predictions: predicted class id per time step.
        n_classes: NC, the number of classes.

    Returns:
        The four metrics at every kept time step.

    Raises:
        ValueError: lengths differ.
    """
    true = _as_labels(labels, "labels")
    pred = _as_labels(predictions, "predictions")
    if true.shape != pred.shape:
        raise ValueError(f"labels has {true.size} steps, predictions {pred.size}")
    keep = true != NO_LABEL
    true, pred = true[keep], pred[keep]
    steps = np.arange(1, true.size + 1, dtype=np.float64)
    classes = np.arange(n_classes)
    is_true = true[:, None] == classes[None, :]  # T × NC
    is_pred = pred[:, None] == classes[None, :]
    positives = np.cumsum(is_true, axis=0).astype(np.float64)
    negatives = steps[:, None] - positives
    tp = np.cumsum(is_true & is_pred, axis=0).astype(np.float64)
    fp = np.cumsum(~is_true & is_pred, axis=0).astype(np.float64)
    tn = np.cumsum(~is_true & ~is_pred, axis=0).astype(np.float64)

    ia = (tp.sum(axis=1) + tn.sum(axis=1)) / (steps * n_classes)
    ip = tp.sum(axis=1) / (tp.sum(axis=1) + fp.sum(axis=1))

    seen = positives > 0
    has_neg = negatives > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(seen, negatives / positives, np.nan)
        wia_c = np.where(
            has_neg, (w * tp + tn / w) / steps[:, None], tp / positives
        )  # per class, 1 when perfect
        weighted_tp = np.where(has_neg, w * tp, tp)
        den = weighted_tp + fp
        cip_c = np.where(den > 0, weighted_tp / den, 0.0)
    wia_c = np.where(seen, wia_c, np.nan)
    cip_c = np.where(seen, cip_c, np.nan)
    n_seen = seen.sum(axis=1)
    wia = np.nansum(wia_c, axis=1) / n_seen
    cip = np.nansum(cip_c, axis=1) / n_seen
    return OnlineSeries(ia=ia, wia=wia, ip=ip, cip=cip)


def transitions(labels: npt.ArrayLike) -> IntArray:
    """Indices i where labels[i] differs from labels[i-1], both labelled.

    Args:
        labels: class id per time step.

    Returns:
        The indices of the first step of each new class.
    """
    values = _as_labels(labels, "labels")
    if values.size < 2:
        return np.zeros(0, dtype=np.int64)
    change = (values[1:] != values[:-1]) & (values[1:] != NO_LABEL) & (values[:-1] != NO_LABEL)
    return (np.flatnonzero(change) + 1).astype(np.int64)


def transition_delays(
    times_s: npt.ArrayLike, labels: npt.ArrayLike, predictions: npt.ArrayLike
) -> list[dict[str, Any]]:
    """The delay of every labelled transition: predicted onset time minus label onset time.

    For the k-th label transition into class b at T_k, the predicted onsets of b (steps where the
    prediction becomes b) are searched strictly between the previous transition T_{k-1} (or the
    start) and the next one T_{k+1} (or the end); the one closest to T_k is taken (the earlier on
    a tie). Negative = predicted early. No onset in that span = missed (delay None).

    Args:
        times_s: time of every step in seconds, increasing.
        labels: true class id per step.
        predictions: predicted (post-processed) class id per step.

    Returns:
        One dict per label transition: from, to (class names), t_label_s, t_pred_s, delay_s.

    Raises:
        ValueError: lengths differ.
    """
    t = np.asarray(times_s, dtype=np.float64)
    true = _as_labels(labels, "labels")
    pred = _as_labels(predictions, "predictions")
    if not (t.shape == true.shape == pred.shape):
        raise ValueError("times, labels and predictions must have the same length")
    label_onsets = transitions(true)
    pred_change = np.zeros(pred.shape, dtype=bool)
    pred_change[1:] = pred[1:] != pred[:-1]
    out: list[dict[str, Any]] = []
    for k, index in enumerate(label_onsets):
        lower = t[label_onsets[k - 1]] if k > 0 else -np.inf
        upper = t[label_onsets[k + 1]] if k + 1 < label_onsets.size else np.inf
        target = true[index]
        candidates = np.flatnonzero(pred_change & (pred == target) & (t > lower) & (t < upper))
        t_label = float(t[index])
        record: dict[str, Any] = {
            "from": CLASS_NAMES[int(true[index - 1])],
            "to": CLASS_NAMES[int(target)],
            "t_label_s": t_label,
            "t_pred_s": None,
            "delay_s": None,
        }
        if candidates.size:
            best = candidates[np.argmin(np.abs(t[candidates] - t_label))]
            record["t_pred_s"] = float(t[best])
            record["delay_s"] = float(t[best] - t_label)
        out.append(record)
    return out

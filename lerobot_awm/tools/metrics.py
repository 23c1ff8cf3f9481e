"""Scores of what the world model says, shared by `diagnose` (held-out frames) and `explain` (closed loop).

Each score comes with what a prediction that ignores the input would get (another sample's target, each slot's
mean position, the majority answer), since a score alone says little.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812


def matched_and_shuffled(
    predicted: torch.Tensor, target: torch.Tensor, valid: torch.Tensor
) -> tuple[list, list]:
    """Cosines (over valid rows) with each sample's own target and with the next sample's.

    predicted, target: (B, T, D); valid: (B, T) bool.
    """
    matched = F.cosine_similarity(predicted, target, dim=-1)
    shuffled = F.cosine_similarity(predicted, target.roll(1, dims=0), dim=-1)
    both = valid & valid.roll(1, dims=0)
    return matched[valid].tolist(), shuffled[both].tolist()


def mean_or_none(values) -> float | None:
    return float(np.mean(values)) if len(values) else None


def motion_metrics(
    real_now: np.ndarray,
    real_future: np.ndarray,
    predicted_now: np.ndarray,
    predicted_future: np.ndarray,
    scored: np.ndarray,
    threshold: float,
    said_moves: np.ndarray | None = None,
) -> dict:
    """Does the prediction say which objects move, and where to?

    Positions (N, K, 3); scored (N, K) bool, the objects to score; `said_moves` (N, K) bool, the prediction's
    "moves" answers (default: predicted displacement above `threshold`). An object really moves when its real
    displacement exceeds `threshold`; the direction cosine is taken over the scored objects that really moved.
    """
    real_motion, predicted_motion = real_future - real_now, predicted_future - predicted_now
    really_moves = np.linalg.norm(real_motion, axis=-1) > threshold  # (N, K)
    if said_moves is None:
        said_moves = np.linalg.norm(predicted_motion, axis=-1) > threshold
    movers = scored & really_moves
    norms = np.linalg.norm(predicted_motion, axis=-1) * np.linalg.norm(real_motion, axis=-1)
    cosine = (predicted_motion * real_motion).sum(-1) / np.maximum(norms, 1e-9)  # (N, K)
    any_scored = bool(scored.any())
    moved_fraction = float(really_moves[scored].mean()) if any_scored else 0.0
    return {
        "moving_object_accuracy": float((said_moves == really_moves)[scored].mean()) if any_scored else None,
        "moving_object_majority_baseline": max(moved_fraction, 1 - moved_fraction) if any_scored else None,
        "direction_cosine": float(cosine[movers].mean()) if movers.any() else None,
        "destination_error_m": float(np.linalg.norm(predicted_future - real_future, axis=-1)[scored].mean())
        if any_scored
        else None,
        "moving_objects_scored": int(movers.sum()),
        "objects_scored": int(scored.sum()),
        "move_threshold_m": threshold,
    }


def readout_report(real_now, real_future, predicted_now, predicted_future, present, threshold) -> dict:
    """Position errors now and H steps ahead, against each slot's mean position and (future) against
    predicting no motion, plus `motion_metrics`.

    All arrays (N, K, 3) except present (N, 2, K) bool (now, future).
    """
    now_ok, both_ok = present[:, 0], present[:, 0] & present[:, 1]

    def slot_mean(real, ok):  # (K, 3)
        return (real * ok[..., None]).sum(0) / np.maximum(ok.sum(0), 1)[:, None]

    def error(predicted, real, ok):
        return float(np.linalg.norm(predicted - real, axis=-1)[ok].mean())

    motion = motion_metrics(real_now, real_future, predicted_now, predicted_future, both_ok, threshold)
    return {
        "position_error_now_m": error(predicted_now, real_now, now_ok),
        "position_error_now_slot_mean_m": error(slot_mean(real_now, now_ok)[None], real_now, now_ok),
        "position_error_future_m": motion.pop("destination_error_m"),
        "position_error_future_slot_mean_m": error(
            slot_mean(real_future, both_ok)[None], real_future, both_ok
        ),
        "position_error_future_if_static_m": error(predicted_now, real_future, both_ok),
        **motion,
    }


PROBE_RIDGE = (0.1, 1.0, 1e1, 1e2, 1e3, 1e4, 1e5)  # strengths tried; the best held-out error is kept


def out_of_fold_positions(features: np.ndarray, positions: np.ndarray, present: np.ndarray,
                          episodes: np.ndarray, folds: int = 5) -> tuple[np.ndarray, np.ndarray, float]:
    """Positions read linearly from features for every frame by a probe fit on the other episodes.

    features (N, F); positions (N, K, 3) metres; present (N, K) bool, the slots that count (fit and scored);
    episodes (N,) episode of each frame. Ridge regression on standardised features, folds of whole episodes
    (frames of one episode are nearly alike, so frame folds would leak). The ridge strength is picked on the
    same folds, so the read is slightly optimistic. Returns (predicted (N, K, 3), each slot's mean position of
    the training folds (N, K, 3), ridge strength).
    """
    groups = np.unique(episodes)
    fold_of = np.searchsorted(groups, episodes) % folds  # (N,)
    target = positions.reshape(len(positions), -1)  # (N, 3K)
    predicted = {alpha: np.zeros(positions.shape) for alpha in PROBE_RIDGE}
    slot_mean = np.zeros(positions.shape)
    for fold in range(min(folds, len(groups))):
        train, test = fold_of != fold, fold_of == fold
        mean, std = features[train].mean(0), features[train].std(0) + 1e-6
        x_train, x_test = (features[train] - mean) / std, (features[test] - mean) / std
        y_mean = target[train].mean(0)
        gram = x_train @ x_train.T  # (n, n): the dual form is cheap when features outnumber frames
        for alpha in PROBE_RIDGE:
            dual = np.linalg.solve(gram + alpha * np.eye(len(gram)), target[train] - y_mean)
            predicted[alpha][test] = (x_test @ x_train.T @ dual + y_mean).reshape(-1, *positions.shape[1:])
        counts = np.maximum(present[train].sum(0), 1)[:, None]  # (K, 1)
        slot_mean[test] = (positions[train] * present[train][..., None]).sum(0) / counts  # (K, 3)

    def error(guess):
        return np.linalg.norm(guess - positions, axis=-1)[present].mean()

    best = min(PROBE_RIDGE, key=lambda alpha: error(predicted[alpha]))
    return predicted[best], slot_mean, best


def position_probe(features: np.ndarray, positions: np.ndarray, present: np.ndarray, episodes: np.ndarray,
                   fit: tuple[np.ndarray, ...] | None = None, folds: int = 5) -> dict:
    """How well object positions can be read linearly from features, on episodes the probe was not fit on,
    against each slot's mean position (arrays as in `out_of_fold_positions`).

    `fit`: (features, positions, present, episodes) of other episodes, e.g. the training data, to fit the
    probe on (`transferred_positions`); the frames given are then only scored. Without it the probe is fit on
    folds of the given episodes themselves, which see few scenes each when the dataset is small.
    """
    if fit is None:
        predicted, slot_mean, ridge = out_of_fold_positions(features, positions, present, episodes, folds)
    else:
        predicted, slot_mean, ridge = transferred_positions(*fit, features, folds)
    errors = np.linalg.norm(predicted - positions, axis=-1)  # (N, K)
    baseline = np.linalg.norm(slot_mean - positions, axis=-1)

    def per_slot(error):
        return [round(float(error[:, k][present[:, k]].mean()), 4) if present[:, k].any() else None
                for k in range(present.shape[1])]

    return {
        "position_error_m": float(errors[present].mean()),
        "slot_mean_error_m": float(baseline[present].mean()),
        "per_slot_error_m": per_slot(errors), "per_slot_slot_mean_error_m": per_slot(baseline),
        "ridge": ridge, "frames": int(len(features)), "episodes": int(len(np.unique(episodes))),
        "features": int(features.shape[1]),
        "fit_on": "other episodes (fit set)" if fit is not None else "folds of these episodes",
        **({"fit_frames": int(len(fit[0])), "fit_episodes": int(len(np.unique(fit[3])))} if fit else {}),
    }


def transferred_positions(fit_features: np.ndarray, fit_positions: np.ndarray, fit_present: np.ndarray,
                          fit_episodes: np.ndarray, features: np.ndarray,
                          folds: int = 5) -> tuple[np.ndarray, np.ndarray, float]:
    """Positions of `features` (N, F) read by a ridge probe fit on every frame of the fit set, with the ridge
    strength picked on folds of the fit set's episodes (the scored frames choose nothing). Returns (predicted
    (N, K, 3), the fit set's mean position per slot (N, K, 3), ridge strength)."""
    ridge = out_of_fold_positions(fit_features, fit_positions, fit_present, fit_episodes, folds)[2]
    mean, std = fit_features.mean(0), fit_features.std(0) + 1e-6
    x_fit, x = (fit_features - mean) / std, (features - mean) / std
    target = fit_positions.reshape(len(fit_positions), -1)  # (n, 3K)
    y_mean = target.mean(0)
    dual = np.linalg.solve(x_fit @ x_fit.T + ridge * np.eye(len(x_fit)), target - y_mean)
    predicted = (x @ x_fit.T @ dual + y_mean).reshape(len(features), *fit_positions.shape[1:])
    counts = np.maximum(fit_present.sum(0), 1)[:, None]  # (K, 1)
    slot_mean = (fit_positions * fit_present[..., None]).sum(0) / counts  # (K, 3)
    return predicted, np.broadcast_to(slot_mean, predicted.shape), ridge


def token_probe(features: np.ndarray, real_now: np.ndarray, real_future: np.ndarray, present: np.ndarray,
                episodes: np.ndarray, threshold: float) -> dict:
    """`readout_report` for positions now and H steps ahead read linearly from features (the future-token
    activations) by `out_of_fold_positions`: what any model's future tokens hold of the objects' motion,
    whether or not training aligned them, so that a policy-only model gets the same scores as a floor.

    features (N, F); real_now, real_future (N, K, 3); present (N, 2, K) bool (now, future); episodes (N,).
    """
    both = present[:, 0] & present[:, 1]  # (N, K): fit on objects seen in both frames
    positions = np.concatenate([real_now, real_future], axis=1)  # (N, 2K, 3)
    scored = np.concatenate([both, both], axis=1)  # (N, 2K)
    predicted, _, ridge = out_of_fold_positions(features, positions, scored, episodes)
    num_slots = real_now.shape[1]
    report = readout_report(
        real_now, real_future, predicted[:, :num_slots], predicted[:, num_slots:], present, threshold
    )
    return {**report, "ridge": ridge, "frames": int(len(features)), "features": int(features.shape[1])}

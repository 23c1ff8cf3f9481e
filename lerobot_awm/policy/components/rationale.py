"""Object-centric rationales: the decoded future tokens as "which object moves where", in words and arrows."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from torch import Tensor

from lerobot_awm.policy.objects import OBJECT_VOCABULARY
from lerobot_awm.utils.files import write_json_atomically

MOVE_THRESHOLD = 0.02  # m: a predicted displacement above this is said to move (rationales and tools)
ONTO_DISTANCE = 0.05  # m: a predicted destination this close to another object reads as "onto" it
AXIS_WORDS = (("right", "left"), ("forward", "back"), ("up", "down"))  # +/- world x, y, z


def _relation(
    index: int, now: np.ndarray, future: np.ndarray, names: list[str], held: np.ndarray
) -> tuple[str, int | None]:
    """Where object `index` goes relative to the others: onto / towards one of them, else a direction; and the
    slot of the other object named (None for a direction).

    Only slots read as holding an object (`held`, (K,) bool) and as another class than the mover are "others"
    ("the button moves onto the button" says nothing).
    """
    others = [j for j in range(len(names)) if j != index and names[j] != names[index] and held[j]]
    if others:
        distances = np.linalg.norm(future[others] - future[index], axis=-1)  # (K-1,)
        if distances.min() < ONTO_DISTANCE:
            other = others[int(distances.argmin())]
            return f"onto the {names[other]}", other
        approach = np.linalg.norm(now[others] - now[index], axis=-1) - np.linalg.norm(
            now[others] - future[index], axis=-1
        )
        if approach.max() > 0.5 * np.linalg.norm(future[index] - now[index]):
            other = others[int(approach.argmax())]
            return f"towards the {names[other]}", other
    displacement = future[index] - now[index]
    axis = int(np.abs(displacement).argmax())
    return AXIS_WORDS[axis][0 if displacement[axis] > 0 else 1], None


def decode_rationales(now: dict[str, Tensor], future: dict[str, Tensor], cameras: list[str],
                      move_threshold: float = MOVE_THRESHOLD) -> list[dict]:
    """Readouts of the decoded current and future object embeddings -> one rationale dict per sample.

    now / future: ObjectReadout outputs with position (B, K, 3), class_scores (B, K, V), box_center
    (B, K, C, 2), presence (B, K). Slots read as empty (presence below one half now) are listed but never said
    to move nor named; `named_slots` lists the slots the sentence names. The linear readout's scores aim at 1
    and 0, so they are clipped to [0, 1] to be read as confidences.
    """
    confidence, classes = (t.numpy() for t in future["class_scores"].float().clamp(0, 1).max(-1))  # (B, K)
    presence = now["presence"].float().clamp(0, 1).numpy()  # (B, K)
    p_now, p_future = now["position"].float().numpy(), future["position"].float().numpy()  # (B, K, 3)
    c_now, c_future = now["box_center"].float().numpy(), future["box_center"].float().numpy()  # (B, K, C, 2)
    moved = np.linalg.norm(p_future - p_now, axis=-1)  # (B, K)
    rationales = []
    for b in range(classes.shape[0]):
        names = [OBJECT_VOCABULARY[c] for c in classes[b].tolist()]
        held = presence[b] >= 0.5  # (K,)
        objects = [
            {
                "slot": k, "name": name, "confidence": round(float(confidence[b, k]), 3),
                "present": bool(held[k]), "presence": round(float(presence[b, k]), 3),
                "position_now": p_now[b, k].round(4).tolist(),
                "position_future": p_future[b, k].round(4).tolist(),
                "distance_moved": round(float(moved[b, k]), 4),
                "moves": bool(moved[b, k] > move_threshold and held[k]),
                "box_center_now": dict(zip(cameras, c_now[b, k].round(4).tolist(), strict=True)),
                "box_center_future": dict(zip(cameras, c_future[b, k].round(4).tolist(), strict=True)),
            }
            for k, name in enumerate(names)
        ]
        movers = [int(k) for k in np.argsort(-moved[b]) if objects[k]["moves"]]
        sentence, named = "nothing moves", []  # named: the slots the sentence speaks of
        if movers:
            relation, other = _relation(movers[0], p_now[b], p_future[b], names, held)
            sentence, named = f"the {names[movers[0]]} moves {relation}", [movers[0]]
            named += [] if other is None else [other]
        moving = [names[k] for k in movers]
        rationales.append({"sentence": sentence, "moving": moving, "named_slots": named, "objects": objects})
    return rationales


class RationaleLog:
    """Writes the rationales of each episode (one JSON per episode and batch index) under `root`.

    Every file is rewritten whole through a temporary file and a rename, so it is never half-written.
    """

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.episode = 0
        self.steps: list[list[dict]] = []

    def new_episode(self) -> None:
        """Start the next episode; a reset before any chunk was predicted (construction, then eval) opens
        none."""
        if self.steps:
            self.episode += 1
        self.steps = []

    def append(self, rationales: list[dict]) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        self.steps.append(rationales)
        for index in range(len(rationales)):
            path = self.root / f"episode_{self.episode:04d}_env{index}.json"
            record = {
                "episode": self.episode,
                "env_index": index,
                "chunks": [
                    {"chunk": i, **step[index]} for i, step in enumerate(self.steps) if index < len(step)
                ],
            }
            write_json_atomically(path, record)


PANEL_MIN_SIZE = 256  # px: frames are upscaled to at least this, so labels and arrows stay readable
PREDICTED, REAL, LABEL = (255, 50, 50), (60, 230, 90), (255, 235, 60)  # arrow, real-future dot, names


def box_centers(boxes: np.ndarray) -> np.ndarray:
    """(K, 4) boxes [x0, y0, x1, y1] as fractions of the image -> (K, 2) centres."""
    boxes = np.asarray(boxes, dtype=np.float32)
    return np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2], axis=-1)


def draw_rationale(
    frame: np.ndarray,
    rationale: dict,
    camera: str,
    *,
    step: int | None = None,
    horizon: int | None = None,
    real_future_centers: np.ndarray | None = None,
) -> np.ndarray:
    """One chunk's rationale as a picture: the (H, W, 3) uint8 frame upscaled to >= 256 px with an arrow from
    each moving object's current to its predicted position, a dot where it really was `horizon` steps later
    (`real_future_centers`, (K, 2) fractions; NaN where the slot held no object), the names, and below the
    frame the whole sentence, the step and a legend. Returns an (H', W', 3) uint8 image."""
    from PIL import Image, ImageDraw, ImageFont

    h, w = frame.shape[:2]
    scale = max(1, -(-PANEL_MIN_SIZE // min(h, w)))  # ceil
    width, height = w * scale, h * scale
    font = ImageFont.load_default(size=max(11, width // 22))
    line_height = font.size + 4
    words = f"step {step}: {rationale['sentence']}" if step is not None else rationale["sentence"]
    caption = _wrap(words, font, width - 8)
    legend = [("predicted motion" + (f" over {horizon} steps" if horizon else ""), PREDICTED)]
    if real_future_centers is not None:
        legend.append(("where it really was" + (f" {horizon} steps later" if horizon else ""), REAL))
    band = line_height * (len(caption) + len(legend)) + 6
    image = Image.new("RGB", (width, height + band), (20, 20, 20))
    image.paste(Image.fromarray(frame).convert("RGB").resize((width, height), Image.Resampling.BICUBIC))
    draw = ImageDraw.Draw(image)
    line = max(2, width // 96)
    for obj in rationale["objects"]:
        if not obj["moves"] or camera not in obj["box_center_now"]:
            continue
        (x0, y0), (x1, y1) = obj["box_center_now"][camera], obj["box_center_future"][camera]
        start, end = (x0 * width, y0 * height), (x1 * width, y1 * height)
        _arrow(draw, start, end, PREDICTED, line, size=max(6, width // 24))
        if real_future_centers is not None and np.isfinite(real_future_centers[obj["slot"]]).all():
            rx, ry = real_future_centers[obj["slot"]]
            radius = max(3, width // 64)
            draw.ellipse(
                [rx * width - radius, ry * height - radius, rx * width + radius, ry * height + radius],
                fill=REAL,
                outline=(0, 0, 0),
            )
        label_x = min(start[0] + line + 2, width - font.getlength(obj["name"]) - 2)  # never clipped
        label_y = min(start[1] + line + 2, height - line_height)
        draw.text((max(2, label_x), max(2, label_y)), obj["name"], fill=LABEL, font=font)
    y = height + 3
    for text in caption:
        draw.text((4, y), text, fill=(255, 255, 255), font=font)
        y += line_height
    for text, colour in legend:
        draw.rectangle([4, y + 3, 4 + line_height - 6, y + line_height - 3], fill=colour)
        draw.text((line_height + 2, y), text, fill=(200, 200, 200), font=font)
        y += line_height
    return np.asarray(image)


def _arrow(draw, start, end, colour, width: int, size: int) -> None:
    draw.line([start, end], fill=colour, width=width)
    angle = np.arctan2(end[1] - start[1], end[0] - start[0])
    for side in (-0.5, 0.5):
        tip = (end[0] - size * np.cos(angle + side), end[1] - size * np.sin(angle + side))
        draw.line([end, tip], fill=colour, width=width)


def _wrap(text: str, font, max_width: int) -> list[str]:
    """Greedy word wrap to `max_width` pixels: the whole sentence is shown, never cut."""
    lines: list[str] = []
    for word in text.split():
        candidate = f"{lines[-1]} {word}" if lines else word
        if lines and font.getlength(candidate) <= max_width:
            lines[-1] = candidate
        else:
            lines.append(word)
    return lines or [""]

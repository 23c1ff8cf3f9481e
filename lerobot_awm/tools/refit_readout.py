"""Fit a checkpoint's object readout to a dataset, in place of the sums it was saved with.

    python -m lerobot_awm.tools.refit_readout --policy-path outputs/train/checkpoints/last/pretrained_model \
        --dataset-root outputs/data --out outputs/train/refit_readout [--frames 2048]

The readout (`object_alignment.ObjectReadout`) is a linear map fit in closed form while the policy trains.
Checkpoints saved before it existed load with an empty one (their rationales read every slot as empty); this
fits it from Psi's predictions on the dataset's frames, read as at inference, and leaves every weight of the
policy unchanged. The dataset must carry object annotations and be recorded like the training data (the
training data itself is the usual choice). `--out` is a complete checkpoint directory (weights, config,
processors), written under a temporary name and renamed into place: complete or absent.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import torch

from lerobot_awm.tools.offline import load_checkpoint, sample_frames


def refit_readout(
    policy_path: str, dataset_root: str, out: Path, frames: int, batch_size: int, seed: int
) -> int:
    """Returns the number of frames the readout was fit to."""
    source = Path(policy_path)
    if out.exists():
        raise FileExistsError(f"--out {out} exists; choose a new directory (the source stays as it is)")
    policy, preprocessor = load_checkpoint(policy_path)
    if not policy.config.object_alignment:
        raise ValueError(f"{policy_path}: this checkpoint was trained without object alignment: no readout.")
    loader = sample_frames(policy.config, dataset_root, frames, batch_size, seed)
    torch.manual_seed(seed)  # the sampling noise of the inference path
    policy.refit_readout(preprocessor(raw) for raw in loader)

    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        shutil.copytree(source, staging, dirs_exist_ok=True)  # processors and anything else saved beside
        policy.save_pretrained(staging)  # then the weights and config.json
        staging.rename(out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return len(loader.dataset)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy-path", required=True, help="checkpoint directory (pretrained_model)")
    parser.add_argument(
        "--dataset-root", required=True, help="LeRobotDataset with object annotations, e.g. the training data"
    )
    parser.add_argument("--out", required=True, type=Path, help="new checkpoint directory to write")
    parser.add_argument("--frames", type=int, default=2048, help="frames sampled from the dataset")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    fitted = refit_readout(
        args.policy_path, args.dataset_root, args.out, args.frames, args.batch_size, args.seed
    )
    print(f"refit_readout: fit to {fitted} frames of {args.dataset_root}; checkpoint written to {args.out}")


if __name__ == "__main__":
    main()

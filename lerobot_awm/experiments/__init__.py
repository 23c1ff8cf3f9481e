"""The experiment runner: policies side by side on the same data, steps, seeds and scenes, with intervals.

python -m lerobot_awm.experiments run benchmarks/experiments/<name>.json
python -m lerobot_awm.experiments report benchmarks/results/<name>.json
"""

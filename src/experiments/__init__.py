"""The paper's experiments on any rig: targets, per-step metrics, the runner, outputs and the summary."""

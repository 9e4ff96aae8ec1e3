"""Training runs on disk: the host loop that trains, evaluates, exports and refines into a run
directory (`training`), checkpoints (`checkpoint`), loading a policy from a file, run
directory or checkpoint (`loading`), training-curve plots (`plots`) and pipeline presets, a
policy made by several commands in a row (`pipeline`)."""

# @package _global_
# The presets' and tasks' own settings (no budget cut).

# The task's own settings.
# @package _global_

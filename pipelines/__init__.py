"""Runnable compositions: mapping, localization, episodes, benchmarks, training."""

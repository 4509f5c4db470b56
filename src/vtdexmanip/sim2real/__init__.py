"""Sim-to-real: domain randomization, image augmentation, teacher -> student distillation, policy export and
a deployment loop (see docs/deploy.md). Import the modules directly; this package imports nothing."""

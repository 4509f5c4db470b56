"""Sim-to-real: teacher -> student distillation, policy export and a deployment loop (see docs/deploy.md).
Domain randomization is `tasks.randomization`, image augmentation `models.augment`. Import the modules
directly; this package imports nothing."""

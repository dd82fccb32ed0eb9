"""Runs of the pose models: one fit-and-test run (:mod:`.experiment`), its folder's names
(:mod:`.layout`), checkpoints, the CPU recipe, Hydra runs, predictions on disk and on the images,
the ONNX export, the constant-guess baseline, figures, and the demo. Commands live in
:mod:`pepso_lightning.cli`; nothing here imports them."""

"""Evaluation: metrics (Dice, silhouette, temporal agreement), inference profiling, figures, and
reading the folders of finished runs."""

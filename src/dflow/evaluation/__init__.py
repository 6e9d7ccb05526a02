"""Evaluation: metrics, streaming scores, inference profiling, the bench's and the match's runners,
and reading the folders of finished runs."""

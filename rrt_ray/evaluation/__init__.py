"""Scoring and recording: the one evaluator every arm is scored by, and a run folder's files."""

"""Evaluation: held-out likelihood and motion-quality metrics, with a report."""

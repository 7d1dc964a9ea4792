"""Evaluation of trained controllers in the batched simulation."""

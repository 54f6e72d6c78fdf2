"""Synthesis: control paths, generation from a trained run, and rendering."""

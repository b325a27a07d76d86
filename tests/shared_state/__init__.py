"""Tests of the pure shared_state package."""

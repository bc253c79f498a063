"""Tests of the labelling stage."""

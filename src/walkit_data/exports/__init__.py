"""Exports of synced/ to other tools: LeRobot v3 datasets and Foxglove-ready MCAP files."""

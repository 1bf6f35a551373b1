"""Calibrating the SUMO world to the data's link times (docs/design.md, "Two worlds")."""

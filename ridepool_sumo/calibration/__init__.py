"""Calibrating the SUMO world to the data's link times (DESIGN.md, "Two worlds")."""

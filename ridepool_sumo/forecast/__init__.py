"""Forecasts of SUMO's link times by departure time: a profile learned offline from earlier runs,
corrected live by what the fleet realises (docs/forecast.md)."""

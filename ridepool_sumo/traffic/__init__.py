"""Background traffic for SUMO scenarios: who drives besides the fleet, how much, and the check
that their congestion reproduces the data's hourly link times."""

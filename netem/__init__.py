"""netem package of wavehil."""

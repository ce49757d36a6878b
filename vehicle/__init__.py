"""vehicle package of wavehil."""

"""shared package of wavehil."""

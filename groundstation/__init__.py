"""The ground-station side of wavehil: the wave-port compensator, setpoints and the real-time process."""

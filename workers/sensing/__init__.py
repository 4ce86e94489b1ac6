"""Sensor models: what a trial's sensors would read, noise included."""

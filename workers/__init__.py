"""Stateless simulation workers: MuJoCo scenes, controllers, sensing, one executor per trial kind."""

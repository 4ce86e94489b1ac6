"""Stateless simulation workers: MuJoCo scenes, controllers, sensing, an executor per trial kind."""

"""Learning environments (vectorised MuJoCo) for the locomotion policy."""

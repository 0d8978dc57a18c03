"""Controllers that run next to the physics (arm holding now; the MPC arrives later)."""

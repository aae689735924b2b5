"""The robot: its pure control law (``agent.control``) and its process (``agent.robot``)."""

"""The plant side of ehydraulic_control: integrator, offline closed-loop runner."""

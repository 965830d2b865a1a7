"""The CANopen device profiles the bridge speaks (CiA 408)."""

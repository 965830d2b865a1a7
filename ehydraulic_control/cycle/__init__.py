"""The compiled rig cycle: SYNC → sample → law → set-point in one GIL-free kernel."""

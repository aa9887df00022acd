"""The simulated rig: a seeded, physically consistent world and the devices that observe it."""

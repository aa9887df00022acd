"""The simulated MCU: the real firmware modules on a virtual HAL, behind a pseudo-terminal."""

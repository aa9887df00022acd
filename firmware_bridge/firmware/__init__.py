"""MicroPython firmware for the rig's RP2040; also importable under CPython by the simulator."""

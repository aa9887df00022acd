"""The MCU link: host protocol and asyncio serial link, MicroPython firmware, simulator."""

"""Robot hardware interfaces, and a loopback UR controller emulator to test them without a robot."""

"""Device emulators on pty pairs so the hardware path runs without hardware (issue 7)."""

"""The control loop: at most 1 kHz, its own thread in the daemon's main process (the field
notes: a thread that sleeps, then spins the last ~200 us, keeps its period; asyncio cannot)."""

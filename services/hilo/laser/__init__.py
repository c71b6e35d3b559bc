"""hilo laser: the rollator's 2D laser on the bus (SCIP 2.0 codec, a sensor emulator on a pty, the `hilo laser` driver)."""

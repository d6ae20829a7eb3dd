"""Runtime safety monitor, independent of the MPC, and the stop-and-hold fallback."""

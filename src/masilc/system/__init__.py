"""The system: agents (eq. 2.1), measurement noise, the plant boundary, the simulator and the graph."""

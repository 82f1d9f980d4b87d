"""The MuJoCo host: the G1 scene with PD drives and terrain slots, and N environments stepped on the CPU."""

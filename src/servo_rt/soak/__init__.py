"""``servo-rt soak``: the daemon against the simulated drive for a long time, with random
moves, random good and bad requests and random injected faults, checked after each one
(servo_rt.soak.runner; the frames and signals it injects: servo_rt.soak.faults; what it
asks for: servo_rt.soak.plan; the entry point inside the network namespace:
servo_rt.soak.stage)."""

"""servo-rt: real-time servo-loop runtime for flexible-joint robots."""

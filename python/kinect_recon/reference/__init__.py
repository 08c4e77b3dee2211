"""NumPy/SciPy reference implementations: readable, trusted versions the Rust core must match."""

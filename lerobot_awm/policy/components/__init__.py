"""The parts the model is built from, one job each: encoders, DiT, alignment heads, MGDA,
rationales."""

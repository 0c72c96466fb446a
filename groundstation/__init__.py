"""Ring-Rotor groundstation package."""

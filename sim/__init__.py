"""Ring-Rotor sim package."""

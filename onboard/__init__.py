"""Ring-Rotor onboard package."""

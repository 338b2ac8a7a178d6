"""The simulated manipulator node around :mod:`redlink.dynamics`."""

"""360-degree people-tracking appliance."""

__version__ = "0.1.0"

"""People as places: where each person stands on the floor, zones and tripwires, privacy sectors of the sphere."""

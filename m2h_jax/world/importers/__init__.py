"""Importers of externally produced worlds (bake half): SoundSpaces 1.0 data."""

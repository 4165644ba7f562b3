"""Pixel goal environments (registered on import)."""

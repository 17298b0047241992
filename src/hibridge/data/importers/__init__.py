"""hibridge.data.importers."""

"""Left/right symmetry: mirror maps, the mirror-world controller, symmetry analysis."""

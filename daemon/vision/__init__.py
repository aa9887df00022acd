"""Vision: the fluorescent marker in the depth camera's frames."""

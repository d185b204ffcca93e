"""Pictures for people: contact sheets and figures (matplotlib / OpenCV, no Blender)."""

"""Code that runs under bpy: the rigged face, scene assembly and rendering."""

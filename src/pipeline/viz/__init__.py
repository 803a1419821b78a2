"""Pictures: point clouds and meshes rendered to PNG, coloured by what is left to grind."""

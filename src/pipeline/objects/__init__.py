"""The workpieces of the paper (Fig. 5): CAD meshes of objects A, B and C, and their sampling."""

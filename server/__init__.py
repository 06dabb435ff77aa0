"""facecast server: the deformation core and the networked hub."""

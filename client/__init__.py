"""facecast Python clients: source, viewer, replayer, tracker, load generator."""

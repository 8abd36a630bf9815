"""Reading and writing files: atomic outputs, images, child processes, progress."""

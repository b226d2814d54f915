// evaluation sources go in this folder.

// host sources go in this folder.

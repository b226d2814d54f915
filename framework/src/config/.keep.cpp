// config sources go in this folder.

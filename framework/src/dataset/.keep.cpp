// dataset sources go in this folder.

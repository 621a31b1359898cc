"""Files: atomic writes, the safe reader of user files, output folders."""

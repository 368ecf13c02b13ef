"""Results on disk: the CSV/JSON tables and the XDMF fields. Written atomically."""

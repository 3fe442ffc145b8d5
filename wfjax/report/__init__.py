"""Reports: the reproduction of the paper's claims, its metrics and statistics."""

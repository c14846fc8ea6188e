"""Workers: each runs one algorithm of ``processing`` on the bus."""

"""Network data and algebra: the multimachine schema, Ybus, power flow, internal nodes, Kron
reduction and the partial structure-preserving TCSC network (Sec. 2.5), TCSC ratings."""

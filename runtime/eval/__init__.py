"""Affordance evaluation on AGD20K-layout data: the paper's SR, NSS and DTM (Sec. 4.1.2)."""

"""Plane-strain shear band of paper section 5.3 (prescribed band with tables; imperfection variant)."""

"""Small self-contained demonstrations (figures of the paper)."""

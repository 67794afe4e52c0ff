"""Reproductions of the paper's figures and tables, each writing results.json and PNG figures."""

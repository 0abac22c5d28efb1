"""Measurements that explain the results, run by hand (python -m scripts.<name>); scripts/README.md lists them."""

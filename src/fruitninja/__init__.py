"""fruitninja: a KUKA iiwa 7 with a katana slices flying fruit in a Drake simulation."""

__version__ = "0.1.0"

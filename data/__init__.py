"""The shipped records (see README.md here); installed as ``bayespend._data``."""

"""robovie-stab: keeps a Robovie-X upright on slopes (after Tavian, Padova 2011)."""
__version__ = "0.1.0"

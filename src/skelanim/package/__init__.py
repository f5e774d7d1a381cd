"""The .spu package: chunks (VODKA) packed into a package (LIU), extracted by type and name (eat)."""
from .format import Package, ChunkEntry, write_package, make_chunk_file, read_chunk_file, VERSION, MAGIC

__all__ = ["Package", "ChunkEntry", "write_package", "make_chunk_file", "read_chunk_file", "VERSION", "MAGIC"]

# Copies for the reader: non-temporal ones for the worker transport (datagen/worker_shm.py), the
# byte-stream-split decode for datagen/shards/pages.py; no dependencies.
nanobind_add_module(_stream_copy NB_STATIC module.cpp stream_copy.cpp)
install(TARGETS _stream_copy LIBRARY DESTINATION datagen)

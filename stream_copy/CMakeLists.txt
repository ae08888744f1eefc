# Non-temporal copies for the reader's worker transport (datagen/worker_shm.py); no dependencies.
nanobind_add_module(_stream_copy NB_STATIC module.cpp stream_copy.cpp)
install(TARGETS _stream_copy LIBRARY DESTINATION datagen)

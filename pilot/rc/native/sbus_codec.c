/* The SBUS frame codec's two per-frame paths in C (pilot/rc/sbus.py keeps the Python
 * reference; tests/rc/test_native_codec.py checks them against it bit for bit):
 *
 *   encode_us(channels_us, flags, footer, offset_us, us_per_count) -> 25 bytes, or None
 *       the frame encode_frame builds: counts round((us - offset) / per) (ties to even, as
 *       Python's round), clipped to 0..2047, packed 11 bits each, channel 1 lowest; None
 *       when channels_us is not a tuple of 16 floats (the Python path takes those).
 *   us_of(frame, us_of_raw) -> tuple of 16 floats
 *       the channels of a valid 25-byte frame as us: us_of_raw[count] for each 11-bit
 *       field (the very float objects of pilot.rc.channels.SBUS_US_OF_RAW).
 *
 * Built with -ffp-contract=off (no fused multiply-add), so the doubles round as Python's. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#define NUM_CHANNELS 16
#define RAW_MAX 2047

static PyObject *encode_us(PyObject *module, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) { PyErr_SetString(PyExc_TypeError, "encode_us() takes 5 arguments"); return NULL; }
    PyObject *ch = args[0];
    long flags = PyLong_AsLong(args[1]), footer = PyLong_AsLong(args[2]);
    double off = PyFloat_AsDouble(args[3]), per = PyFloat_AsDouble(args[4]);
    if (PyErr_Occurred()) return NULL;
    if (flags < 0 || flags > 255 || footer < 0 || footer > 255) {
        PyErr_SetString(PyExc_ValueError, "flags and footer must be bytes (0..255)");
        return NULL;
    }
    if (!PyTuple_CheckExact(ch) || PyTuple_GET_SIZE(ch) != NUM_CHANNELS) Py_RETURN_NONE;
    unsigned char b[25] = {0};
    b[0] = 0x0F;
    int bit = 0;
    for (int i = 0; i < NUM_CHANNELS; i++, bit += 11) {
        PyObject *v = PyTuple_GET_ITEM(ch, i);
        if (!PyFloat_CheckExact(v)) Py_RETURN_NONE;
        double r = nearbyint((PyFloat_AS_DOUBLE(v) - off) / per);
        if (!isfinite(r)) Py_RETURN_NONE;  /* (RcFrame has no such value; Python decides) */
        unsigned int raw = r < 0.0 ? 0u : (r > (double)RAW_MAX ? (unsigned int)RAW_MAX : (unsigned int)r);
        int byte = 1 + bit / 8, shift = bit % 8;
        unsigned int w = raw << shift;  /* at most 3 bytes wide */
        b[byte] |= (unsigned char)(w & 0xFF);
        b[byte + 1] |= (unsigned char)((w >> 8) & 0xFF);
        if (w >> 16) b[byte + 2] |= (unsigned char)(w >> 16);
    }
    b[23] = (unsigned char)flags;
    b[24] = (unsigned char)footer;
    return PyBytes_FromStringAndSize((const char *)b, 25);
}

static PyObject *us_of(PyObject *module, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) { PyErr_SetString(PyExc_TypeError, "us_of() takes 2 arguments"); return NULL; }
    PyObject *table = args[1];
    if (!PyTuple_CheckExact(table) || PyTuple_GET_SIZE(table) != RAW_MAX + 1) {
        PyErr_SetString(PyExc_TypeError, "us_of_raw must be a tuple of 2048 values");
        return NULL;
    }
    Py_buffer view;
    if (PyObject_GetBuffer(args[0], &view, PyBUF_SIMPLE) < 0) return NULL;
    if (view.len != 25) {
        PyBuffer_Release(&view);
        PyErr_Format(PyExc_ValueError, "an SBUS frame is 25 bytes, got %zd", view.len);
        return NULL;
    }
    const unsigned char *b = (const unsigned char *)view.buf;
    PyObject *out = PyTuple_New(NUM_CHANNELS);
    if (!out) { PyBuffer_Release(&view); return NULL; }
    int bit = 0;
    for (int i = 0; i < NUM_CHANNELS; i++, bit += 11) {
        int byte = 1 + bit / 8, shift = bit % 8;
        unsigned int w = b[byte] | (unsigned int)b[byte + 1] << 8 | (byte + 2 < 23 ? (unsigned int)b[byte + 2] << 16 : 0u);
        PyObject *us = PyTuple_GET_ITEM(table, (w >> shift) & RAW_MAX);
        Py_INCREF(us);
        PyTuple_SET_ITEM(out, i, us);
    }
    PyBuffer_Release(&view);
    return out;
}

static PyMethodDef methods[] = {
    {"encode_us", (PyCFunction)(void (*)(void))encode_us, METH_FASTCALL,
     "encode_us(channels_us, flags, footer, offset_us, us_per_count) -> 25 bytes or None"},
    {"us_of", (PyCFunction)(void (*)(void))us_of, METH_FASTCALL, "us_of(frame, us_of_raw) -> 16 us"},
    {NULL}
};

static struct PyModuleDef moduledef = {
    PyModuleDef_HEAD_INIT, "sbus_codec", "pilot.rc.sbus's per-frame encode and decode in C", -1, methods
};

PyMODINIT_FUNC PyInit_sbus_codec(void) { return PyModule_Create(&moduledef); }

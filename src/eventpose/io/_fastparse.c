/* A dedicated parser for the Event Camera Dataset's events.txt lines ``t x y p``.
 *
 * parse_events(data, t, x, y, p) -> (num_rows, num_lines, code, bad_line)
 *
 *   data: a bytes-like of complete lines (the last one may lack its newline);
 *   t, x, y, p: writable contiguous buffers of float64, uint16, uint16, int8 (memoryviews of
 *     numpy arrays), each with room for at least len(data) // 8 + 1 rows;
 *   num_rows: data lines written (rows 0 .. num_rows - 1 of each output);
 *   num_lines: newlines seen (all of them when code == 0);
 *   code: 0 for success, else one of the PARSE_* reasons below, and bad_line is the 0-based index
 *     of the first line the parser refused (rows before it are written, nothing after it).
 *
 * The grammar is a subset of the one eventpose.io.text accepts, with the same values; anything
 * outside it is refused, and the Python side then reads the block the old way (which also names
 * the bad line). Lines end with LF; blanks are space, tab, CR, VT, FF (as bytes.split()), around
 * and between fields; an empty line or one whose first non-blank is '#' is skipped.
 *
 *   t: [+-]? digits [. digits*] | [+-]? . digits, optionally followed by [eE] [+-]? digits.
 *      Without an exponent and with a mantissa <= 2^53 and <= 22 decimals, the value is the
 *      mantissa divided by an exact power of ten: one correctly rounded IEEE operation, so equal
 *      to Python's float(). Otherwise strtod_l in the "C" locale (glibc's is correctly rounded).
 *      Overflow and underflow are refused, so t is always finite.
 *   x, y: [+] digits, at most 65535.
 *   p: [+-]? digits with the value 0, 1 or -1, written as that value (the caller maps 0 to -1:
 *      the polarity convention is applied in one place, eventpose.io.ecd).
 *
 * The parse runs without the GIL, so Python threads can parse parts of a block at once.
 *
 * store_records(records, itemsize, offsets, width, height, prev_t, sort, t, x, y, p)
 *   -> (code, index, num_backwards, last_t)
 *
 *   records: a C-contiguous bytes-like of packed records of `itemsize` bytes, as a camera
 *     decoder hands them (faery's: t uint64 at 0, x uint16 at 8, y uint16 at 10, p bool or a 0/1
 *     byte at 12); offsets: (t, x, y, p) byte offsets of the fields in a record;
 *   t, x, y, p: outputs as parse_events' (float64, uint16, uint16, int8), room for every record;
 *   one pass: each record is checked (x < width, y < height, p 0 or 1, t not below the time
 *   before it, prev_t for the first) and written as t / 1e6 (t read as int64: the float64
 *   nearest to its seconds), x, y and p as -1/+1. With sort, a time going back is counted
 *   (num_backwards) instead of refused, and prev_t and last_t are the greatest time so far;
 *   without, last_t is the last record's time.
 *   code: 0, or STORE_BAD_X / _Y / _P / _T at the 0-based record index, where the pass stopped:
 *     the caller then checks the records the slow way, which names what is wrong.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <errno.h>
#include <locale.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum {
    PARSE_OK = 0,
    PARSE_BAD_T = 1,        /* t is not a number in the accepted form, or not finite */
    PARSE_BAD_X = 2,        /* x is not an integer 0..65535 */
    PARSE_BAD_Y = 3,
    PARSE_BAD_P = 4,        /* p is not 0, 1, -1 or +1 */
    PARSE_FIELDS = 5,       /* fewer or more than 4 fields (or junk after a number) */
    PARSE_CAPACITY = 6,     /* the outputs are too small */
};

#define MAX_TOKEN 64
#define MAX_EXACT_MANTISSA (UINT64_C(1) << 53)

static const double POW10[23] = {
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11,
    1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
};

static locale_t c_locale = (locale_t)0;

static inline int is_blank(unsigned char c) {
    return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f';
}

static inline int is_digit(unsigned char c) { return (unsigned char)(c - '0') < 10; }

/* After a field: a blank, a newline or the end of the data. */
static inline int ends_field(const unsigned char *p, const unsigned char *end) {
    return p == end || is_blank(*p) || *p == '\n';
}

/* The correctly rounded value of the token [start, stop) with strtod_l; 0 if it is refused. */
static int parse_double_slow(const unsigned char *start, const unsigned char *stop, double *out) {
    char token[MAX_TOKEN + 1];
    size_t n = (size_t)(stop - start);
    if (n == 0 || n > MAX_TOKEN || c_locale == (locale_t)0)
        return 0;
    memcpy(token, start, n);
    token[n] = '\0';
    char *tail;
    errno = 0;
    double v = strtod_l(token, &tail, c_locale);
    if (tail != token + n || errno == ERANGE || !isfinite(v))
        return 0;
    *out = v;
    return 1;
}

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
#define HAVE_SWAR 1
/* Whether the 8 bytes of v (little-endian) are all ASCII digits. */
static inline int are_8_digits(uint64_t v) {
    return ((v & UINT64_C(0xF0F0F0F0F0F0F0F0)) |
            (((v + UINT64_C(0x0606060606060606)) & UINT64_C(0xF0F0F0F0F0F0F0F0)) >> 4)) ==
           UINT64_C(0x3333333333333333);
}

/* The value of 8 ASCII digits loaded little-endian (the first digit in the lowest byte). */
static inline uint32_t value_of_8_digits(uint64_t v) {
    const uint64_t mask = UINT64_C(0x000000FF000000FF);
    const uint64_t mul1 = UINT64_C(0x000F424000000064); /* 100 + (1000000 << 32) */
    const uint64_t mul2 = UINT64_C(0x0000271000000001); /* 1 + (10000 << 32) */
    v -= UINT64_C(0x3030303030303030);
    v = (v * 10) + (v >> 8);
    v = (((v & mask) * mul1) + (((v >> 16) & mask) * mul2)) >> 32;
    return (uint32_t)v;
}
#else
#define HAVE_SWAR 0
#endif

#define MAX_MANTISSA_DIGITS 19 /* 10^19 < 2^64: no overflow */

/* Accumulate the digits at p into *mantissa (and count them in *num_digits), eight at a time
 * where possible; stop at a non-digit or before the count would pass MAX_MANTISSA_DIGITS. */
static inline const unsigned char *scan_digits(const unsigned char *p, const unsigned char *end,
                                               uint64_t *mantissa, int *num_digits) {
    uint64_t m = *mantissa;
    int n = *num_digits;
#if HAVE_SWAR
    while (end - p >= 8 && n + 8 <= MAX_MANTISSA_DIGITS) {
        uint64_t v;
        memcpy(&v, p, 8);
        if (!are_8_digits(v))
            break;
        m = m * 100000000 + value_of_8_digits(v);
        p += 8;
        n += 8;
    }
#endif
    while (p < end && is_digit(*p) && n < MAX_MANTISSA_DIGITS) {
        m = m * 10 + (uint64_t)(*p - '0');
        p++;
        n++;
    }
    *mantissa = m;
    *num_digits = n;
    return p;
}

/* t at *pp: see the grammar above. Advances *pp past the token. */
static inline int parse_time(const unsigned char **pp, const unsigned char *end, double *out) {
    const unsigned char *p = *pp, *start = p;
    int negative = 0;
    if (p < end && (*p == '+' || *p == '-')) {
        negative = *p == '-';
        p++;
    }
    uint64_t mantissa = 0;
    int num_digits = 0, num_decimals = 0, slow = 0;
    p = scan_digits(p, end, &mantissa, &num_digits);
    if (p < end && *p == '.') {
        const unsigned char *decimals = ++p;
        p = scan_digits(p, end, &mantissa, &num_digits);
        num_decimals = (int)(p - decimals);
    }
    if (p < end && is_digit(*p)) { /* too many digits for the mantissa: strtod reads it all */
        slow = 1;
        int seen_dot = 0;
        for (const unsigned char *q = start; q < p; q++)
            seen_dot |= *q == '.';
        for (; p < end && (is_digit(*p) || (*p == '.' && !seen_dot)); p++)
            seen_dot |= *p == '.';
    }
    if (num_digits == 0)
        return 0;
    if (p < end && (*p == 'e' || *p == 'E')) {
        p++;
        if (p < end && (*p == '+' || *p == '-'))
            p++;
        if (p == end || !is_digit(*p))
            return 0;
        while (p < end && is_digit(*p))
            p++;
        slow = 1;
    }
    if (!ends_field(p, end))
        return 0;
    *pp = p;
    if (slow || mantissa > MAX_EXACT_MANTISSA || num_decimals > 22)
        return parse_double_slow(start, p, out);
    double v = (double)mantissa; /* exact: mantissa <= 2^53 */
    if (num_decimals)
        v /= POW10[num_decimals]; /* exact / exact: one correctly rounded division */
    *out = negative ? -v : v;
    return 1;
}

/* x or y at *pp: [+] digits, at most 65535. */
static inline int parse_pixel(const unsigned char **pp, const unsigned char *end, uint16_t *out) {
    const unsigned char *p = *pp;
    if (p < end && *p == '+')
        p++;
    if (p == end || !is_digit(*p))
        return 0;
    uint32_t v = 0;
    for (; p < end && is_digit(*p); p++) {
        v = v * 10 + (uint32_t)(*p - '0');
        if (v > 65535)
            return 0;
    }
    if (!ends_field(p, end))
        return 0;
    *pp = p;
    *out = (uint16_t)v;
    return 1;
}

/* p at *pp: an integer 0, 1 or -1 (any sign, leading zeros), written as its value. */
static inline int parse_polarity(const unsigned char **pp, const unsigned char *end, int8_t *out) {
    const unsigned char *p = *pp;
    int negative = 0;
    if (p < end && (*p == '+' || *p == '-')) {
        negative = *p == '-';
        p++;
    }
    if (p == end || !is_digit(*p))
        return 0;
    unsigned v = 0;
    for (; p < end && is_digit(*p); p++) {
        v = v * 10 + (unsigned)(*p - '0');
        if (v > 1)
            return 0;
    }
    if (!ends_field(p, end))
        return 0;
    *pp = p;
    *out = negative ? -(int8_t)v : (int8_t)v; /* -0 is 0 */
    return 1;
}

/* Skip blanks; 1 if at least one was skipped and a field may follow on this line. */
static inline int next_field(const unsigned char **pp, const unsigned char *end) {
    const unsigned char *p = *pp;
    while (p < end && is_blank(*p))
        p++;
    int ok = p != *pp && p < end && *p != '\n';
    *pp = p;
    return ok;
}

typedef struct {
    Py_ssize_t num_rows;
    Py_ssize_t num_lines;
    int code;
} ParseResult;

static ParseResult parse(const unsigned char *p, const unsigned char *end, double *t, uint16_t *x,
                         uint16_t *y, int8_t *pol, Py_ssize_t capacity) {
    ParseResult r = {0, 0, PARSE_OK};
    while (p < end) {
        while (p < end && is_blank(*p))
            p++;
        if (p == end)
            break;
        if (*p == '\n') {
            p++;
            r.num_lines++;
            continue;
        }
        if (*p == '#') {
            const unsigned char *nl = memchr(p, '\n', (size_t)(end - p));
            if (nl == NULL)
                break;
            p = nl + 1;
            r.num_lines++;
            continue;
        }
        if (r.num_rows >= capacity) {
            r.code = PARSE_CAPACITY;
            return r;
        }
        Py_ssize_t i = r.num_rows;
        if (!parse_time(&p, end, &t[i])) {
            r.code = PARSE_BAD_T;
            return r;
        }
        if (!next_field(&p, end)) {
            r.code = PARSE_FIELDS;
            return r;
        }
        if (!parse_pixel(&p, end, &x[i])) {
            r.code = PARSE_BAD_X;
            return r;
        }
        if (!next_field(&p, end)) {
            r.code = PARSE_FIELDS;
            return r;
        }
        if (!parse_pixel(&p, end, &y[i])) {
            r.code = PARSE_BAD_Y;
            return r;
        }
        if (!next_field(&p, end)) {
            r.code = PARSE_FIELDS;
            return r;
        }
        if (!parse_polarity(&p, end, &pol[i])) {
            r.code = PARSE_BAD_P;
            return r;
        }
        while (p < end && is_blank(*p))
            p++;
        if (p < end) {
            if (*p != '\n') {
                r.code = PARSE_FIELDS;
                return r;
            }
            p++;
            r.num_lines++;
        }
        r.num_rows++;
    }
    return r;
}

/* A writable C-contiguous buffer of items of `itemsize` bytes and struct format `format`. */
static int get_output(PyObject *obj, Py_buffer *view, Py_ssize_t itemsize, char format, const char *name) {
    if (PyObject_GetBuffer(obj, view, PyBUF_WRITABLE | PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) < 0)
        return -1;
    const char *f = view->format ? view->format : "B";
    if (*f == '@' || *f == '=' || *f == '<')
        f++;
    if (view->itemsize != itemsize || f[0] != format || f[1] != '\0') {
        PyErr_Format(PyExc_TypeError, "%s must be a buffer of format '%c' (itemsize %zd), got '%s' (itemsize %zd)",
                     name, format, itemsize, view->format ? view->format : "B", view->itemsize);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* The outputs t, x, y, p (float64, uint16, uint16, int8 buffers) of objs into views; on failure
 * none is held. */
static int get_columns(PyObject *const objs[4], Py_buffer views[4]) {
    static const struct { Py_ssize_t itemsize; char format; const char *name; } spec[4] = {
        {8, 'd', "t"}, {2, 'H', "x"}, {2, 'H', "y"}, {1, 'b', "p"}};
    for (int k = 0; k < 4; k++) {
        if (get_output(objs[k], &views[k], spec[k].itemsize, spec[k].format, spec[k].name) < 0) {
            while (k--)
                PyBuffer_Release(&views[k]);
            return -1;
        }
    }
    return 0;
}

static void release_columns(Py_buffer views[4]) {
    for (int k = 0; k < 4; k++)
        PyBuffer_Release(&views[k]);
}

/* The rows all four columns have room for. */
static Py_ssize_t columns_capacity(const Py_buffer views[4]) {
    Py_ssize_t capacity = views[0].len / 8;
    for (int k = 1; k < 4; k++)
        if (views[k].len / views[k].itemsize < capacity)
            capacity = views[k].len / views[k].itemsize;
    return capacity;
}

static PyObject *parse_events(PyObject *self, PyObject *args) {
    PyObject *objs[4];
    Py_buffer data, cols[4];
    if (!PyArg_ParseTuple(args, "y*OOOO:parse_events", &data, &objs[0], &objs[1], &objs[2], &objs[3]))
        return NULL;
    PyObject *result = NULL;
    if (get_columns(objs, cols) == 0) {
        Py_ssize_t capacity = columns_capacity(cols);
        const unsigned char *start = (const unsigned char *)data.buf;
        ParseResult r;
        Py_BEGIN_ALLOW_THREADS
        r = parse(start, start + data.len, (double *)cols[0].buf, (uint16_t *)cols[1].buf, (uint16_t *)cols[2].buf,
                  (int8_t *)cols[3].buf, capacity);
        Py_END_ALLOW_THREADS
        result = Py_BuildValue("(nnin)", r.num_rows, r.num_lines, r.code, r.code ? r.num_lines : (Py_ssize_t)-1);
        release_columns(cols);
    }
    PyBuffer_Release(&data);
    return result;
}

enum { STORE_OK = 0, STORE_BAD_T = 1, STORE_BAD_X = 2, STORE_BAD_Y = 3, STORE_BAD_P = 4 };

typedef struct {
    int code;
    Py_ssize_t index, num_backwards;
    int64_t last_t;
} StoreResult;

static StoreResult store(const unsigned char *r, Py_ssize_t n, Py_ssize_t itemsize, const Py_ssize_t *offsets,
                         long width, long height, int64_t prev_t, int sort, double *t, uint16_t *x, uint16_t *y,
                         int8_t *p) {
    StoreResult out = {STORE_OK, -1, 0, prev_t};
    int64_t before = prev_t, greatest = prev_t;
    for (Py_ssize_t i = 0; i < n; i++, r += itemsize) {
        int64_t ti;
        uint16_t xi, yi;
        memcpy(&ti, r + offsets[0], 8);
        memcpy(&xi, r + offsets[1], 2);
        memcpy(&yi, r + offsets[2], 2);
        unsigned char pi = r[offsets[3]];
        int code = xi >= width ? STORE_BAD_X : yi >= height ? STORE_BAD_Y : pi > 1 ? STORE_BAD_P : STORE_OK;
        if (code == STORE_OK && ti < before) {
            if (sort)
                out.num_backwards++;
            else
                code = STORE_BAD_T;
        }
        if (code != STORE_OK) {
            out.code = code;
            out.index = i;
            return out;
        }
        before = ti;
        if (ti > greatest)
            greatest = ti;
        t[i] = (double)ti / 1e6;
        x[i] = xi;
        y[i] = yi;
        p[i] = pi ? 1 : -1;
    }
    out.last_t = sort ? greatest : before;
    return out;
}

static PyObject *store_records(PyObject *self, PyObject *args) {
    PyObject *objs[4];
    Py_buffer data, cols[4];
    Py_ssize_t itemsize, offsets[4];
    long width, height;
    long long prev_t;
    int sort;
    if (!PyArg_ParseTuple(args, "y*n(nnnn)llLpOOOO:store_records", &data, &itemsize, &offsets[0], &offsets[1],
                          &offsets[2], &offsets[3], &width, &height, &prev_t, &sort, &objs[0], &objs[1], &objs[2],
                          &objs[3]))
        return NULL;
    PyObject *result = NULL;
    static const Py_ssize_t sizes[4] = {8, 2, 2, 1};
    if (itemsize < 1 || data.len % itemsize) {
        PyErr_Format(PyExc_ValueError, "records of %zd bytes are not a whole number of %zd-byte records", data.len,
                     itemsize);
        goto done;
    }
    for (int k = 0; k < 4; k++) {
        if (offsets[k] < 0 || offsets[k] + sizes[k] > itemsize) {
            PyErr_Format(PyExc_ValueError, "field %d at offset %zd does not fit a %zd-byte record", k, offsets[k],
                         itemsize);
            goto done;
        }
    }
    if (get_columns(objs, cols) < 0)
        goto done;
    Py_ssize_t n = data.len / itemsize;
    if (columns_capacity(cols) < n) {
        PyErr_Format(PyExc_ValueError, "the outputs have room for fewer than the %zd records", n);
    } else {
        StoreResult r;
        Py_BEGIN_ALLOW_THREADS
        r = store((const unsigned char *)data.buf, n, itemsize, offsets, width, height, (int64_t)prev_t, sort,
                  (double *)cols[0].buf, (uint16_t *)cols[1].buf, (uint16_t *)cols[2].buf, (int8_t *)cols[3].buf);
        Py_END_ALLOW_THREADS
        result = Py_BuildValue("(innL)", r.code, r.index, r.num_backwards, (long long)r.last_t);
    }
    release_columns(cols);
done:
    PyBuffer_Release(&data);
    return result;
}

static PyMethodDef methods[] = {
    {"parse_events", parse_events, METH_VARARGS,
     "parse_events(data, t, x, y, p) -> (num_rows, num_lines, code, bad_line): parse 't x y p' lines "
     "of the bytes-like data into float64 / uint16 / uint16 / int8 buffers; code 0 on success, "
     "else the reason the 0-based line bad_line was refused. Releases the GIL."},
    {"store_records", store_records, METH_VARARGS,
     "store_records(records, itemsize, offsets, width, height, prev_t, sort, t, x, y, p) -> (code, index, "
     "num_backwards, last_t): check packed camera records and write them into float64 s / uint16 / uint16 / "
     "int8 buffers in one pass; code 0 on success, else why record index stopped it. Releases the GIL."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_fastparse",
    "A dedicated C parser for events.txt lines 't x y p' (see eventpose.io.text), and the one-pass store "
    "of a camera's packed records (eventpose.io.columns).", -1, methods,
};

PyMODINIT_FUNC PyInit__fastparse(void) {
    if (c_locale == (locale_t)0)
        c_locale = newlocale(LC_NUMERIC_MASK, "C", (locale_t)0);
    if (c_locale == (locale_t)0)
        return PyErr_SetFromErrno(PyExc_OSError);
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    static const struct { const char *name; int value; } codes[] = {
        {"PARSE_OK", PARSE_OK}, {"PARSE_BAD_T", PARSE_BAD_T}, {"PARSE_BAD_X", PARSE_BAD_X},
        {"PARSE_BAD_Y", PARSE_BAD_Y}, {"PARSE_BAD_P", PARSE_BAD_P}, {"PARSE_FIELDS", PARSE_FIELDS},
        {"PARSE_CAPACITY", PARSE_CAPACITY}, {"STORE_OK", STORE_OK}, {"STORE_BAD_T", STORE_BAD_T},
        {"STORE_BAD_X", STORE_BAD_X}, {"STORE_BAD_Y", STORE_BAD_Y}, {"STORE_BAD_P", STORE_BAD_P},
    };
    for (size_t i = 0; i < sizeof codes / sizeof codes[0]; i++) {
        if (PyModule_AddIntConstant(m, codes[i].name, codes[i].value) < 0) {
            Py_DECREF(m);
            return NULL;
        }
    }
    return m;
}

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

/* A small integer at *pp, ending its field: [+] digits (or [+|-] digits where `minus_ok`), at most
   `max`, any leading zeros; written as its value (-0 is 0). x and y: at most 65535, no '-'; p: 0,
   1 or -1. */
static inline int parse_bounded(const unsigned char **pp, const unsigned char *end, uint32_t max, int minus_ok,
                                int32_t *out) {
    const unsigned char *p = *pp;
    int negative = 0;
    if (p < end && (*p == '+' || (minus_ok && *p == '-'))) {
        negative = *p == '-';
        p++;
    }
    if (p == end || !is_digit(*p))
        return 0;
    uint32_t v = 0;
    for (; p < end && is_digit(*p); p++) {
        v = v * 10 + (uint32_t)(*p - '0');
        if (v > max)
            return 0;
    }
    if (!ends_field(p, end))
        return 0;
    *pp = p;
    *out = negative ? -(int32_t)v : (int32_t)v;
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
/* the line's fields in order, each one's failure its own code */
#define FIELD_OR_FAIL(ok, failure) \
    if (!(ok)) {                   \
        r.code = (failure);        \
        return r;                  \
    }
        FIELD_OR_FAIL(parse_time(&p, end, &t[i]), PARSE_BAD_T)
        int32_t v;
        FIELD_OR_FAIL(next_field(&p, end), PARSE_FIELDS)
        FIELD_OR_FAIL(parse_bounded(&p, end, 65535, 0, &v), PARSE_BAD_X)
        x[i] = (uint16_t)v;
        FIELD_OR_FAIL(next_field(&p, end), PARSE_FIELDS)
        FIELD_OR_FAIL(parse_bounded(&p, end, 65535, 0, &v), PARSE_BAD_Y)
        y[i] = (uint16_t)v;
        FIELD_OR_FAIL(next_field(&p, end), PARSE_FIELDS)
        FIELD_OR_FAIL(parse_bounded(&p, end, 1, 1, &v), PARSE_BAD_P)
        pol[i] = (int8_t)v;
#undef FIELD_OR_FAIL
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

static PyObject *parse_events(PyObject *self, PyObject *args) {
    /* the output columns t, x, y, p: their buffers' item sizes and struct formats */
    static const struct { Py_ssize_t itemsize; char format; const char *name; } columns[4] = {
        {8, 'd', "t"}, {2, 'H', "x"}, {2, 'H', "y"}, {1, 'b', "p"},
    };
    PyObject *objs[4];
    Py_buffer data, views[4];
    if (!PyArg_ParseTuple(args, "y*OOOO:parse_events", &data, &objs[0], &objs[1], &objs[2], &objs[3]))
        return NULL;
    PyObject *result = NULL;
    int num_views = 0;
    Py_ssize_t capacity = PY_SSIZE_T_MAX; /* rows: what the shortest column holds */
    for (; num_views < 4; num_views++) {
        if (get_output(objs[num_views], &views[num_views], columns[num_views].itemsize, columns[num_views].format,
                       columns[num_views].name) < 0)
            goto done;
        if (views[num_views].len / columns[num_views].itemsize < capacity)
            capacity = views[num_views].len / columns[num_views].itemsize;
    }
    const unsigned char *start = (const unsigned char *)data.buf;
    ParseResult r;
    Py_BEGIN_ALLOW_THREADS
    r = parse(start, start + data.len, (double *)views[0].buf, (uint16_t *)views[1].buf, (uint16_t *)views[2].buf,
              (int8_t *)views[3].buf, capacity);
    Py_END_ALLOW_THREADS
    result = Py_BuildValue("(nnin)", r.num_rows, r.num_lines, r.code, r.code ? r.num_lines : (Py_ssize_t)-1);
done:
    while (num_views > 0)
        PyBuffer_Release(&views[--num_views]);
    PyBuffer_Release(&data);
    return result;
}

static PyMethodDef methods[] = {
    {"parse_events", parse_events, METH_VARARGS,
     "parse_events(data, t, x, y, p) -> (num_rows, num_lines, code, bad_line): parse 't x y p' lines "
     "of the bytes-like data into float64 / uint16 / uint16 / int8 buffers; code 0 on success, "
     "else the reason the 0-based line bad_line was refused. Releases the GIL."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_fastparse",
    "A dedicated C parser for events.txt lines 't x y p' (see eventpose.io.text).", -1, methods,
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
        {"PARSE_CAPACITY", PARSE_CAPACITY},
    };
    for (size_t i = 0; i < sizeof codes / sizeof codes[0]; i++) {
        if (PyModule_AddIntConstant(m, codes[i].name, codes[i].value) < 0) {
            Py_DECREF(m);
            return NULL;
        }
    }
    return m;
}

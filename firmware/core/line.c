/* Line protocol parser (docs/protocol.md). Hardware-free; see line.h. */
#include "line.h"

#include "bytes.h"
#include "progmem.h"

void line_init(line_buf_t *b)
{
    b->len = 0;
    b->error = LINE_OK;
    b->cr_pending = 0;
}

static void line_fail(line_buf_t *b, uint8_t code)
{
    if (b->error == LINE_OK) /* the first problem of a line is the one reported */
        b->error = code;
}

uint8_t line_feed(line_buf_t *b, uint8_t byte)
{
    if (byte == LINE_CANCEL_BYTE) {
        line_init(b);
        return 0;
    }
    if (byte == '\n') {
        b->cr_pending = 0; /* "\r\n": the CR is part of the terminator */
        return 1;
    }
    if (b->cr_pending) { /* a CR not followed by LF is a stray control byte */
        b->cr_pending = 0;
        line_fail(b, LINE_ERR_BAD_BYTE);
    }
    if (byte == '\r') {
        b->cr_pending = 1;
        return 0;
    }
    if ((byte < 0x20u && byte != '\t') || byte > 0x7eu) {
        line_fail(b, LINE_ERR_BAD_BYTE);
        return 0;
    }
    if (b->len >= LINE_MAX_CHARS) { /* rejected whole: keep swallowing until the newline */
        line_fail(b, LINE_ERR_TOO_LONG);
        return 0;
    }
    b->text[b->len++] = (char)byte;
    return 0;
}

void line_mark_overrun(line_buf_t *b)
{
    line_fail(b, LINE_ERR_OVERRUN);
}

int32_t line_kappa_q32(int32_t radius_mm)
{
    /* |r| as unsigned: INT32_MIN has no positive int32 twin. */
    uint32_t r = radius_mm < 0 ? 0u - (uint32_t)radius_mm : (uint32_t)radius_mm;
    /* round(2^32 / r) = floor((2^32 + r/2) / r) = 1 + floor((2^32 - r + r/2) / r); the last
     * numerator fits 32 bits for 2 < r. One division per command, never in the tick. */
    uint32_t q = 1u + (0u - r + (r >> 1)) / r;
    return radius_mm < 0 ? -(int32_t)q : (int32_t)q;
}

static char lower(char c)
{
    return (c >= 'A' && c <= 'Z') ? (char)(c - 'A' + 'a') : c;
}

enum { KW_CHARS = 10 };
typedef struct {
    char word[KW_CHARS]; /* lowercase, NUL-padded */
    uint8_t kind;        /* line_cmd_kind_t */
    uint8_t nargs;
} line_keyword_t;

/* In flash on AVR: string literals would otherwise sit in RAM. */
static const line_keyword_t KEYWORDS[] CORE_CONST_DATA = {
    {"drive", LINE_CMD_DRIVE, 2},   {"stop", LINE_CMD_STOP, 0},
    {"run", LINE_CMD_RUN, 0},       {"pause", LINE_CMD_PAUSE, 0},
    {"resume", LINE_CMD_RESUME, 0}, {"?", LINE_CMD_STATUS, 0},
    {"version", LINE_CMD_VERSION, 0}, {"telemetry", LINE_CMD_TELEMETRY, 1},
    {"load", LINE_CMD_LOAD, 3},     {"data", LINE_CMD_DATA, 3},
    {"crab", LINE_CMD_CRAB, 2},     {"sync", LINE_CMD_SYNC, 1},
    {"forget", LINE_CMD_FORGET, 0}, {"set", LINE_CMD_SET, 2},
    {"get", LINE_CMD_GET, 1},       {"defaults", LINE_CMD_DEFAULTS, 0},
    {"stage", LINE_CMD_STAGE, 2},   {"commit", LINE_CMD_COMMIT, 0},
};
static const char INF_WORD[] CORE_CONST_DATA = "inf";
static const char STOP_WORD[] CORE_CONST_DATA = "stop";
static const char PAUSE_WORD[] CORE_CONST_DATA = "pause";

/* Token equals the lowercase keyword in constant data, case-insensitively. */
static uint8_t word_is(const char *tok, uint8_t len, const char *kw)
{
    uint8_t i = 0;
    if (len >= KW_CHARS)
        return 0;
    for (; i < len; i++) {
        if (lower(tok[i]) != (char)CORE_READ_U8(&kw[i]))
            return 0;
    }
    return CORE_READ_U8(&kw[i]) == 0;
}

static uint8_t is_inf(const char *tok, uint8_t len)
{
    if (len > 0 && (tok[0] == '-' || tok[0] == '+'))
        return word_is(tok + 1, (uint8_t)(len - 1), INF_WORD);
    return word_is(tok, len, INF_WORD);
}

/* A decimal integer with optional sign, |value| <= 2^31 - 1. */
static uint8_t parse_int(const char *tok, uint8_t len, int32_t *out)
{
    uint8_t i = 0, neg = 0;
    uint32_t v = 0;
    if (len > 0 && (tok[0] == '-' || tok[0] == '+')) {
        neg = tok[0] == '-';
        i = 1;
    }
    if (i == len)
        return 0;
    for (; i < len; i++) {
        char c = tok[i];
        if (c < '0' || c > '9')
            return 0;
        uint32_t digit = (uint32_t)(c - '0');
        /* v·10 + digit <= 2^31 - 1 = 214748364·10 + 7, without a division */
        if (v > UINT32_C(214748364) || (v == UINT32_C(214748364) && digit > 7u))
            return 0;
        v = v * 10u + digit;
    }
    *out = neg ? -(int32_t)v : (int32_t)v;
    return 1;
}

/* A decimal integer 0..max (a u16 or u8 field of an upload line). */
static uint8_t parse_uint(const char *tok, uint8_t len, uint16_t max, uint16_t *out)
{
    int32_t v = 0;
    if (!parse_int(tok, len, &v) || v < 0 || v > (int32_t)max)
        return 0;
    *out = (uint16_t)v;
    return 1;
}

static uint8_t hex_digit(char c)
{
    c = lower(c);
    if (c >= '0' && c <= '9')
        return (uint8_t)(c - '0');
    if (c >= 'a' && c <= 'f')
        return (uint8_t)(c - 'a' + 10);
    return 0xffu;
}

/* 2·n hex digits (either case) -> n bytes, 1 <= n <= max; returns n, 0 if malformed. */
static uint8_t parse_hex(const char *tok, uint8_t len, uint8_t *out, uint8_t max)
{
    if (len == 0 || (len & 1u) || len / 2u > max)
        return 0;
    for (uint8_t i = 0; i < len; i += 2) {
        const uint8_t hi = hex_digit(tok[i]), lo = hex_digit(tok[i + 1]);
        if (hi > 15u || lo > 15u)
            return 0;
        out[i / 2u] = (uint8_t)((hi << 4) | lo);
    }
    return (uint8_t)(len / 2u);
}

/* Exactly four hex digits, most significant first. */
static uint8_t parse_crc(const char *tok, uint8_t len, uint16_t *out)
{
    uint8_t b[2];
    if (len != 4 || parse_hex(tok, len, b, 2) != 2)
        return 0;
    *out = (uint16_t)((uint16_t)b[0] << 8 | b[1]);
    return 1;
}

/* `load V N CRC` and `data OFF HEX CRC` (docs/link.md). A `data` line's CRC covers its offset
 * (2 bytes, little-endian) and its bytes: a line garbled on the wire is a bad line here,
 * before the upload decoder (core/upload.c) ever sees it. */
static uint8_t parse_upload(line_cmd_t *out, const char *const *tok, const uint8_t *tlen)
{
    uint16_t a = 0, crc = 0;
    if (out->kind == LINE_CMD_LOAD) {
        if (!parse_uint(tok[1], tlen[1], 0xffu, &a) || !parse_uint(tok[2], tlen[2], 0xffffu, &out->size))
            return LINE_ERR_BAD_NUMBER;
        if (!parse_crc(tok[3], tlen[3], &out->crc))
            return LINE_ERR_BAD_HEX;
        out->version = (uint8_t)a;
        return LINE_OK;
    }
    if (!parse_uint(tok[1], tlen[1], 0xffffu, &out->offset))
        return LINE_ERR_BAD_NUMBER;
    out->data_len = parse_hex(tok[2], tlen[2], out->data, LINE_DATA_MAX);
    if (out->data_len == 0 || !parse_crc(tok[3], tlen[3], &out->crc))
        return LINE_ERR_BAD_HEX;
    crc = crc16_update(crc16_update(CRC16_INIT, (uint8_t)out->offset), (uint8_t)(out->offset >> 8));
    for (uint8_t i = 0; i < out->data_len; i++)
        crc = crc16_update(crc, out->data[i]);
    return crc == out->crc ? LINE_OK : LINE_ERR_CHUNK_CRC;
}

enum { LINE_MAX_TOKENS = 4 };

uint8_t line_parse(line_buf_t *b, line_cmd_t *out)
{
    const char *tok[LINE_MAX_TOKENS];
    uint8_t tlen[LINE_MAX_TOKENS];
    uint8_t n = 0, i = 0, code = b->error;
    const uint8_t len = b->len;

    line_init(b); /* the text stays readable below: only len/error are reset */
    out->kind = LINE_CMD_EMPTY;
    out->straight = 0;
    out->radius_mm = 0;
    out->kappa_q32 = 0;
    out->speed_mm_s = 0;
    out->phi_cdeg = 0;
    out->period_ms = 0;
    out->version = 0;
    out->data_len = 0;
    out->offset = 0;
    out->size = 0;
    out->crc = 0;
    out->setting = 0;
    out->value = 0;
    if (code != LINE_OK)
        return code;

    uint8_t too_many = 0;
    while (i < len) {
        while (i < len && (b->text[i] == ' ' || b->text[i] == '\t'))
            i++;
        if (i == len)
            break;
        if (n == LINE_MAX_TOKENS) { /* reported once the command word is known */
            too_many = 1;
            break;
        }
        const uint8_t start = i;
        while (i < len && b->text[i] != ' ' && b->text[i] != '\t')
            i++;
        tok[n] = &b->text[start];
        tlen[n] = (uint8_t)(i - start);
        n++;
    }
    if (n == 0)
        return LINE_OK; /* blank line */

    uint8_t nargs = 0, k = 0;
    for (; k < sizeof KEYWORDS / sizeof KEYWORDS[0]; k++) {
        if (word_is(tok[0], tlen[0], KEYWORDS[k].word)) {
            out->kind = CORE_READ_U8(&KEYWORDS[k].kind);
            nargs = CORE_READ_U8(&KEYWORDS[k].nargs);
            break;
        }
    }
    if (k == sizeof KEYWORDS / sizeof KEYWORDS[0])
        return LINE_ERR_UNKNOWN_COMMAND;
    if (n - 1 < nargs) {
        out->kind = LINE_CMD_EMPTY;
        return LINE_ERR_MISSING_ARGUMENT;
    }
    if (too_many || n - 1 > nargs) {
        out->kind = LINE_CMD_EMPTY;
        return LINE_ERR_EXTRA_ARGUMENT;
    }

    if (out->kind == LINE_CMD_DRIVE) {
        int32_t radius = 0, speed = 0;
        const uint8_t straight = is_inf(tok[1], tlen[1]);
        if ((!straight && !parse_int(tok[1], tlen[1], &radius)) || !parse_int(tok[2], tlen[2], &speed)) {
            out->kind = LINE_CMD_EMPTY;
            return LINE_ERR_BAD_NUMBER;
        }
        if (!straight && radius >= -2 && radius <= 2) { /* beyond the kappa format (±0.5 /mm) */
            out->kind = LINE_CMD_EMPTY;
            return LINE_ERR_RADIUS;
        }
        out->straight = straight;
        out->radius_mm = radius;
        out->kappa_q32 = straight ? 0 : line_kappa_q32(radius);
        out->speed_mm_s = speed;
    } else if (out->kind == LINE_CMD_CRAB) {
        int32_t phi = 0, speed = 0;
        if (!parse_int(tok[1], tlen[1], &phi) || !parse_int(tok[2], tlen[2], &speed)) {
            out->kind = LINE_CMD_EMPTY;
            return LINE_ERR_BAD_NUMBER;
        }
        out->phi_cdeg = phi;
        out->speed_mm_s = speed;
    } else if (out->kind == LINE_CMD_SET || out->kind == LINE_CMD_GET || out->kind == LINE_CMD_STAGE) {
        uint16_t id = 0;
        int32_t value = 0;
        if (!parse_uint(tok[1], tlen[1], 0xffu, &id)
            || (out->kind != LINE_CMD_GET && !parse_int(tok[2], tlen[2], &value))) {
            out->kind = LINE_CMD_EMPTY;
            return LINE_ERR_BAD_NUMBER;
        }
        out->setting = (uint8_t)id;
        out->value = value;
    } else if (out->kind == LINE_CMD_SYNC) {
        if (!parse_uint(tok[1], tlen[1], 0xffffu, &out->offset)) {
            out->kind = LINE_CMD_EMPTY;
            return LINE_ERR_BAD_NUMBER;
        }
    } else if (out->kind == LINE_CMD_TELEMETRY) {
        int32_t period = 0;
        if (!parse_int(tok[1], tlen[1], &period) || period < 0) {
            out->kind = LINE_CMD_EMPTY;
            return LINE_ERR_BAD_NUMBER;
        }
        if (period > 60000) {
            out->kind = LINE_CMD_EMPTY;
            return LINE_ERR_PERIOD;
        }
        out->period_ms = (uint16_t)period;
    } else if (out->kind == LINE_CMD_LOAD || out->kind == LINE_CMD_DATA) {
        const uint8_t upload_code = parse_upload(out, tok, tlen);
        if (upload_code != LINE_OK) {
            out->kind = LINE_CMD_EMPTY;
            out->data_len = 0;
            return upload_code;
        }
    }
    return LINE_OK;
}

uint8_t line_is_urgent(const line_buf_t *b)
{
    /* the one word, with optional blanks around it, and no framing error */
    uint8_t i = 0, len = b->len;
    if (b->error != LINE_OK)
        return 0;
    while (i < len && (b->text[i] == ' ' || b->text[i] == '\t'))
        i++;
    while (len > i && (b->text[len - 1] == ' ' || b->text[len - 1] == '\t'))
        len--;
    return word_is(&b->text[i], (uint8_t)(len - i), STOP_WORD) || word_is(&b->text[i], (uint8_t)(len - i), PAUSE_WORD);
}

/* Scenario files: IR levels and UART input, turned into events at exact cycles. */
#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "sim.h"

static size_t events_cap;
static unsigned events_order;

void events_add(struct event ev)
{
    if (H.n_events == events_cap) {
        events_cap = events_cap ? 2 * events_cap : 64;
        H.events = realloc(H.events, events_cap * sizeof *H.events);
        if (!H.events) {
            fprintf(stderr, "omnigen-sim: error: out of memory\n");
            exit(1);
        }
    }
    ev.order = events_order++;
    H.events[H.n_events++] = ev;
}

static int event_cmp(const void *a, const void *b)
{
    const struct event *x = a, *y = b;
    if (x->cycle != y->cycle)
        return x->cycle < y->cycle ? -1 : 1;
    return x->order < y->order ? -1 : (x->order > y->order);
}

/* Files need not be sorted; equal times keep their file order. */
void events_sort(void)
{
    qsort(H.events, H.n_events, sizeof *H.events, event_cmp);
}

static int parse_time(const char *s, uint64_t *cycle)
{
    char *end;
    errno = 0;
    double t_s = strtod(s, &end);
    if (end == s || *end || errno || !isfinite(t_s) || t_s < 0)
        return -1;
    *cycle = (uint64_t)llround(t_s * H.freq_hz);
    return 0;
}

static char *trim(char *s)
{
    while (isspace((unsigned char)*s))
        s++;
    size_t n = strlen(s);
    while (n && isspace((unsigned char)s[n - 1]))
        s[--n] = 0;
    return s;
}

static FILE *open_script(const char *path, char *err, size_t err_len)
{
    FILE *f = fopen(path, "r");
    if (!f)
        snprintf(err, err_len, "%s: %s", path, strerror(errno));
    return f;
}

/* The next line of a script with words in it, split at blanks into at most `max` words ('#'
 * starts a comment, blank lines are skipped): their count (max + 1 when there are more), or -1
 * at the end of the file. *lineno counts the lines read. */
static int next_words(FILE *f, char *line, int size, int *lineno, char **tok, int max)
{
    while (fgets(line, size, f)) {
        ++*lineno;
        char *hash = strchr(line, '#');
        if (hash)
            *hash = 0;
        char *s = trim(line);
        if (!*s)
            continue;
        int n = 0;
        for (char *p = strtok(s, " \t"); p && n <= max; p = strtok(NULL, " \t"))
            tok[n++] = p;
        return n;
    }
    return -1;
}

/* Lines "t_s sensor level"; sensor = channel index or pin name; '#' starts a comment. */
int script_load_ir(const char *path, char *err, size_t err_len)
{
    FILE *f = open_script(path, err, err_len);
    if (!f)
        return -1;
    char line[1024];
    char *tok[4];
    int lineno = 0, rc = 0, n;
    while ((n = next_words(f, line, sizeof line, &lineno, tok, 3)) >= 0) {
        struct event ev = {.kind = EV_IR};
        if (n != 3) {
            snprintf(err, err_len, "%s:%d: expected 't_s sensor level'", path, lineno);
            rc = -1;
        } else if (parse_time(tok[0], &ev.cycle) != 0) {
            snprintf(err, err_len, "%s:%d: bad time '%s' (seconds >= 0)", path, lineno, tok[0]);
            rc = -1;
        } else if ((ev.ir_ch = ir_lookup(tok[1])) < 0) {
            snprintf(err, err_len, "%s:%d: unknown sensor '%s' (index 0..%d or an --ir pin)",
                     path, lineno, tok[1], H.groups[ROLE_IR].count - 1);
            rc = -1;
        } else if (strcmp(tok[2], "0") != 0 && strcmp(tok[2], "1") != 0) {
            snprintf(err, err_len, "%s:%d: bad level '%s' (0 or 1)", path, lineno, tok[2]);
            rc = -1;
        }
        if (rc)
            break;
        ev.ir_level = tok[2][0] - '0';
        events_add(ev);
    }
    fclose(f);
    return rc;
}

/* The role of a pin the harness already watches (servo, motor, dir, ir, probe), or NULL. */
const char *watched_role(char port, int bit)
{
    for (int r = 0; r < ROLE_COUNT; r++)
        for (int i = 0; i < H.groups[r].count; i++)
            if (H.groups[r].pins[i].port == port && H.groups[r].pins[i].bit == bit)
                return role_name((enum pin_role)r);
    return NULL;
}

/* Lines 't_s PXn level': a pin driven from outside (an encoder's channels) from t_s on. */
int script_load_pins(const char *path, char *err, size_t err_len)
{
    FILE *f = open_script(path, err, err_len);
    if (!f)
        return -1;
    char line[1024];
    char *tok[4];
    int lineno = 0, rc = 0, n;
    while ((n = next_words(f, line, sizeof line, &lineno, tok, 3)) >= 0) {
        struct event ev = {.kind = EV_PIN};
        const char *role;
        if (n != 3) {
            snprintf(err, err_len, "%s:%d: expected 't_s pin level' (e.g. 0.5 PE5 1)", path, lineno);
            rc = -1;
        } else if (parse_time(tok[0], &ev.cycle) != 0) {
            snprintf(err, err_len, "%s:%d: bad time '%s' (seconds >= 0)", path, lineno, tok[0]);
            rc = -1;
        } else if (strlen(tok[1]) != 3 || (tok[1][0] != 'P' && tok[1][0] != 'p') || tok[1][2] < '0' ||
                   tok[1][2] > '7' || !pin_input_irq((char)(tok[1][1] & ~0x20), tok[1][2] - '0')) {
            snprintf(err, err_len, "%s:%d: bad pin '%s' (a pin of %s, e.g. PE5)", path, lineno, tok[1], H.mcu);
            rc = -1;
        } else if (strcmp(tok[2], "0") != 0 && strcmp(tok[2], "1") != 0) {
            snprintf(err, err_len, "%s:%d: bad level '%s' (0 or 1)", path, lineno, tok[2]);
            rc = -1;
        } else if ((role = watched_role((char)(tok[1][1] & ~0x20), tok[1][2] - '0')) != NULL) {
            snprintf(err, err_len, "%s:%d: pin '%s' is the harness's %s pin (drive IR pins with --ir-scenario; "
                     "a pin script drives other inputs)", path, lineno, tok[1], role);
            rc = -1;
        }
        if (rc)
            break;
        ev.pin_port = (char)(tok[1][1] & ~0x20);
        ev.pin_bit = tok[1][2] - '0';
        ev.ir_level = tok[2][0] - '0';
        events_add(ev);
    }
    fclose(f);
    return rc;
}

static int hex_digit(int c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    c = tolower(c);
    return (c >= 'a' && c <= 'f') ? c - 'a' + 10 : -1;
}

/* C-style escapes: \n \r \t \0 \\ \" \' \xNN (two hex digits). */
static int unescape(const char *s, uint8_t *out, size_t *out_len, char *what, size_t what_len)
{
    size_t n = 0;
    for (; *s; s++) {
        if (*s != '\\') {
            out[n++] = (uint8_t)*s;
            continue;
        }
        s++;
        switch (*s) {
        case 'n': out[n++] = '\n'; break;
        case 'r': out[n++] = '\r'; break;
        case 't': out[n++] = '\t'; break;
        case '0': out[n++] = 0; break;
        case '\\': out[n++] = '\\'; break;
        case '"': out[n++] = '"'; break;
        case '\'': out[n++] = '\''; break;
        case 'x': {
            int hi = s[1] ? hex_digit((unsigned char)s[1]) : -1;
            int lo = hi >= 0 && s[2] ? hex_digit((unsigned char)s[2]) : -1;
            if (lo < 0) {
                snprintf(what, what_len, "bad escape '\\x%.2s' (two hex digits)", s + 1);
                return -1;
            }
            out[n++] = (uint8_t)(hi << 4 | lo);
            s += 2;
            break;
        }
        case 0:
            snprintf(what, what_len, "text ends in a lone backslash");
            return -1;
        default:
            snprintf(what, what_len, "unknown escape '\\%c'", *s);
            return -1;
        }
    }
    *out_len = n;
    return 0;
}

/* Lines "t_s<TAB>text"; the text is sent as given (add \n yourself). */
int script_load_uart(const char *path, char *err, size_t err_len)
{
    FILE *f = open_script(path, err, err_len);
    if (!f)
        return -1;
    char *line = NULL;
    size_t cap = 0;
    ssize_t got;
    int lineno = 0, rc = 0;
    while ((got = getline(&line, &cap, f)) >= 0) {
        lineno++;
        if (got && line[got - 1] == '\n')
            line[--got] = 0;
        if (got && line[got - 1] == '\r')
            line[--got] = 0;
        char *first = line;
        while (*first == ' ')
            first++;
        if (!*first || *first == '#')
            continue;
        char *tab = strchr(line, '\t');
        if (!tab) {
            snprintf(err, err_len, "%s:%d: expected 't_s<TAB>text'", path, lineno);
            rc = -1;
            break;
        }
        *tab = 0;
        struct event ev = {.kind = EV_UART};
        char *t = trim(line);
        if (parse_time(t, &ev.cycle) != 0) {
            snprintf(err, err_len, "%s:%d: bad time '%s' (seconds >= 0)", path, lineno, t);
            rc = -1;
            break;
        }
        ev.bytes = malloc(strlen(tab + 1) + 1);
        char what[128];
        if (!ev.bytes || unescape(tab + 1, ev.bytes, &ev.len, what, sizeof what) != 0) {
            snprintf(err, err_len, "%s:%d: %s", path, lineno, ev.bytes ? what : "out of memory");
            free(ev.bytes);
            rc = -1;
            break;
        }
        events_add(ev);
    }
    free(line);
    fclose(f);
    return rc;
}

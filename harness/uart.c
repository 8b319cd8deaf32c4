/*
 * USART0: scripted and pty input with simavr's XON/XOFF flow control, output as lines,
 * and the pseudo-terminal bridge.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>

#include "avr_uart.h"
#include "sim.h"

#define UART_NAME '0'
#define TX_LINE_MAX 4096 /* a longer run without '\n' is cut into lines */
#define PTY_READ_CHUNK 256

/* One block of input (a script line or a pty read), delivered in order. */
struct rx_item {
    uint8_t *bytes;
    size_t len, pos;
    const char *source;
    struct rx_item *next;
};

static struct {
    avr_irq_t *input_irq;
    int xon;                  /* simavr's fifo accepts bytes */
    struct rx_item *head, *tail;
    uint8_t tx_line[TX_LINE_MAX];
    size_t tx_len;
    uint64_t tx_first_cycle;
    uint64_t pty_dropped_bytes;
    uint32_t pty_refused_baud; /* the client rate last refused (warned once per rate) */
    int pty_slave_fd;
} U;

static void emit_tx_line(int partial)
{
    trace_printf("{\"t\":%llu,\"ev\":\"uart_tx\",\"t_end\":%llu,\"line\":",
                 (unsigned long long)U.tx_first_cycle, (unsigned long long)H.avr->cycle);
    trace_json_bytes(U.tx_line, U.tx_len);
    trace_printf(partial ? ",\"partial\":true}\n" : "}\n");
    U.tx_len = 0;
    if (H.control)
        control_note(NOTE_TX_LINE);
}

static void uart_output_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    uint8_t byte = (uint8_t)value;
    if (H.control)
        control_note_tx_byte(byte);
    if (H.pty_mode && H.pty_master_fd >= 0) {
        /* Nobody reading the pty must not stall the simulation: drop when full. */
        if (write(H.pty_master_fd, &byte, 1) != 1)
            U.pty_dropped_bytes++;
    }
    if (U.tx_len == 0)
        U.tx_first_cycle = H.avr->cycle;
    if (byte == '\n') {
        if (U.tx_len && U.tx_line[U.tx_len - 1] == '\r')
            U.tx_len--;
        emit_tx_line(0);
        return;
    }
    U.tx_line[U.tx_len++] = byte;
    if (U.tx_len == TX_LINE_MAX)
        emit_tx_line(1);
}

/* Hand queued bytes to simavr while its fifo has room. */
static void uart_push(void)
{
    while (U.xon && U.head) {
        struct rx_item *item = U.head;
        if (item->pos == 0) {
            trace_printf("{\"t\":%llu,\"ev\":\"uart_rx\",\"src\":\"%s\",\"text\":",
                         (unsigned long long)H.avr->cycle, item->source);
            trace_json_bytes(item->bytes, item->len);
            trace_printf("}\n");
        }
        while (U.xon && item->pos < item->len)
            avr_raise_irq(U.input_irq, item->bytes[item->pos++]); /* may raise XOFF */
        if (item->pos < item->len)
            break;
        U.head = item->next;
        if (!U.head)
            U.tail = NULL;
        free(item->bytes);
        free(item);
    }
}

static void uart_xon_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    U.xon = 1;
    uart_push();
}

static void uart_xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    U.xon = !value;
}

void uart_queue(const uint8_t *bytes, size_t len, const char *source)
{
    if (!len)
        return;
    struct rx_item *item = calloc(1, sizeof *item);
    if (item)
        item->bytes = malloc(len);
    if (!item || !item->bytes) {
        fprintf(stderr, "omnigen-sim: error: out of memory\n");
        exit(1);
    }
    memcpy(item->bytes, bytes, len);
    item->len = len;
    item->source = source;
    if (U.tail)
        U.tail->next = item;
    else
        U.head = item;
    U.tail = item;
    uart_push();
}

size_t uart_pending_bytes(void)
{
    size_t n = 0;
    for (struct rx_item *item = U.head; item; item = item->next)
        n += item->len - item->pos;
    return n;
}

int uart_attach(char *err, size_t err_len)
{
    uint32_t flags = 0;
    if (avr_ioctl(H.avr, AVR_IOCTL_UART_GET_FLAGS(UART_NAME), &flags) != 0) {
        snprintf(err, err_len, "%s has no USART0", H.mcu);
        return -1;
    }
    /* No console echo of the firmware's output, and no host sleeps while it polls. */
    flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(H.avr, AVR_IOCTL_UART_SET_FLAGS(UART_NAME), &flags);
    U.input_irq = avr_io_getirq(H.avr, AVR_IOCTL_UART_GETIRQ(UART_NAME), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(H.avr, AVR_IOCTL_UART_GETIRQ(UART_NAME),
                                          UART_IRQ_OUTPUT),
                            uart_output_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(H.avr, AVR_IOCTL_UART_GETIRQ(UART_NAME),
                                          UART_IRQ_OUT_XON),
                            uart_xon_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(H.avr, AVR_IOCTL_UART_GETIRQ(UART_NAME),
                                          UART_IRQ_OUT_XOFF),
                            uart_xoff_hook, NULL);
    U.pty_slave_fd = -1;
    return 0;
}

/* A reset clears RXEN without an XOFF: bytes would be dropped until RXEN is set again. */
void uart_after_reset(void)
{
    U.xon = 0;
    if (U.tx_len)
        emit_tx_line(1);
}

void uart_finish(void)
{
    if (U.tx_len)
        emit_tx_line(1);
    if (U.pty_dropped_bytes)
        fprintf(stderr, "omnigen-sim: %llu output bytes dropped (pty not read)\n",
                (unsigned long long)U.pty_dropped_bytes);
}

/* ---- pseudo-terminal ------------------------------------------------------------------- */

int pty_open(char *err, size_t err_len)
{
    int master, slave;
    char name[256];
    if (openpty(&master, &slave, name, NULL, NULL) != 0) {
        snprintf(err, err_len, "openpty: %s", strerror(errno));
        return -1;
    }
    struct termios tio;
    if (tcgetattr(slave, &tio) == 0) {
        cfmakeraw(&tio);
        tcsetattr(slave, TCSANOW, &tio);
    }
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    /* Keeping our slave fd open means a client closing its end never hangs up the
     * master (no EIO storms between clients). */
    U.pty_slave_fd = slave;
    H.pty_master_fd = master;
    printf("%s\n", name);
    fflush(stdout);
    return 0;
}

/* Wait up to timeout_ms for pty input and queue whatever arrived. */
void pty_poll(int timeout_ms)
{
    if (H.pty_master_fd < 0)
        return;
    struct pollfd pfd = {.fd = H.pty_master_fd, .events = POLLIN};
    if (poll(&pfd, 1, timeout_ms) <= 0 || !(pfd.revents & POLLIN))
        return;
    uint8_t buf[PTY_READ_CHUNK];
    ssize_t n = read(H.pty_master_fd, buf, sizeof buf);
    if (n <= 0)
        return;
    uint32_t client = H.baud ? pty_client_baud(U.pty_slave_fd) : 0;
    if (client && client != H.baud) {
        /* a UART at another rate would read garbage: refuse the bytes, say why (once per rate) */
        if (client != U.pty_refused_baud)
            fprintf(stderr, "omnigen-sim: the pty is set to %u bit/s, the firmware's line to %u: input "
                            "dropped (open it at the robot's mcu.baud, %u)\n",
                    (unsigned)client, (unsigned)H.baud, (unsigned)H.baud);
        U.pty_refused_baud = client;
        return;
    }
    uart_queue(buf, (size_t)n, "pty");
}

/* The network between netlab's hosts (tests/ros/netlab.py): forwards every IPv4 packet a
 * host writes into its TUN device to the TUN device of the host it is addressed to
 * (multicast and broadcast to every other host), after a delay ± jitter (uniform), a loss
 * and a reordering rate (netem's semantics: a reordered packet goes at once, ahead of the
 * delayed ones), per packet and per crossing, with a seeded generator.
 *
 * Written in C because the same loop in Python cost ~40 µs of CPU per packet, at the top
 * real-time priority: 60 % of a core in a real-time run across hosts, taken from the very
 * control loop it was measuring (2 cores). netlab.py makes the hosts and their TUN devices
 * and hands the open descriptors to this process.
 *
 *   netlab_relay STATS_JSON DELAY_US JITTER_US LOSS REORDER SEED NAME=FD=A.B.C.D [...]
 *
 * SIGTERM or SIGINT: writes STATS_JSON a last time and exits 0 (also written every second).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <poll.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>
#include <unistd.h>
#include <arpa/inet.h>

#define MAX_HOSTS 16
#define MTU 65536

typedef struct { char name[64]; int fd; uint32_t addr; long sent, received; } host_t;
typedef struct { int64_t due; uint64_t seq; int to; int len; unsigned char *data; } item_t;

static host_t hosts[MAX_HOSTS];
static int nhosts;
static item_t *heap;
static size_t heap_len, heap_cap;
static volatile sig_atomic_t stop;
static long forwarded, dropped, reordered, multicast, unroutable;
static long long bytes;
static uint64_t rng_state;
static const char *stats_path;
static long delay_us, jitter_us;
static double loss, reorder;
static unsigned long seed;

static void on_signal(int sig) { (void)sig; stop = 1; }

static int64_t now_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000 + ts.tv_nsec / 1000;
}

/* xorshift64*: uniform in [0, 1) */
static double uniform(void) {
    rng_state ^= rng_state >> 12; rng_state ^= rng_state << 25; rng_state ^= rng_state >> 27;
    return (double)((rng_state * 2685821657736338717ULL) >> 11) / 9007199254740992.0;
}

static int before(const item_t *a, const item_t *b) {
    return a->due < b->due || (a->due == b->due && a->seq < b->seq);
}

static void push(item_t it) {
    if (heap_len == heap_cap) {
        heap_cap = heap_cap ? 2 * heap_cap : 1024;
        heap = realloc(heap, heap_cap * sizeof(item_t));
        if (!heap) { perror("netlab_relay: realloc"); exit(1); }
    }
    size_t i = heap_len++;
    heap[i] = it;
    while (i && before(&heap[i], &heap[(i - 1) / 2])) {
        item_t t = heap[i]; heap[i] = heap[(i - 1) / 2]; heap[(i - 1) / 2] = t;
        i = (i - 1) / 2;
    }
}

static item_t pop(void) {
    item_t top = heap[0];
    heap[0] = heap[--heap_len];
    size_t i = 0;
    for (;;) {
        size_t l = 2 * i + 1, r = l + 1, m = i;
        if (l < heap_len && before(&heap[l], &heap[m])) m = l;
        if (r < heap_len && before(&heap[r], &heap[m])) m = r;
        if (m == i) break;
        item_t t = heap[i]; heap[i] = heap[m]; heap[m] = t;
        i = m;
    }
    return top;
}

static void write_stats(const char *scheduling) {
    char tmp[4096];
    snprintf(tmp, sizeof tmp, "%s.tmp", stats_path);
    FILE *f = fopen(tmp, "w");
    if (!f) return;
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    double cpu = ru.ru_utime.tv_sec + ru.ru_utime.tv_usec / 1e6 + ru.ru_stime.tv_sec + ru.ru_stime.tv_usec / 1e6;
    fprintf(f, "{\"condition\": {\"delay_ms\": %g, \"jitter_ms\": %g, \"loss\": %g, \"reorder\": %g, \"seed\": %lu}, "
               "\"hosts\": {", delay_us / 1e3, jitter_us / 1e3, loss, reorder, seed);
    for (int i = 0; i < nhosts; i++)
        fprintf(f, "%s\"%s\": {\"sent\": %ld, \"received\": %ld}", i ? ", " : "", hosts[i].name, hosts[i].sent,
                hosts[i].received);
    fprintf(f, "}, \"forwarded\": %ld, \"dropped\": %ld, \"reordered\": %ld, \"multicast\": %ld, "
               "\"unroutable\": %ld, \"bytes\": %lld, \"scheduling\": \"%s\", \"cpu_seconds\": %.3f, "
               "\"relay\": \"C\"}\n", forwarded, dropped, reordered, multicast, unroutable, bytes, scheduling, cpu);
    fclose(f);
    rename(tmp, stats_path);
}

int main(int argc, char **argv) {
    if (argc < 8) {
        fprintf(stderr, "usage: %s STATS_JSON DELAY_US JITTER_US LOSS REORDER SEED NAME=FD=ADDR...\n", argv[0]);
        return 2;
    }
    stats_path = argv[1];
    delay_us = atol(argv[2]);
    jitter_us = atol(argv[3]);
    loss = atof(argv[4]);
    reorder = atof(argv[5]);
    seed = strtoul(argv[6], NULL, 10);
    rng_state = 0x9E3779B97F4A7C15ULL ^ (seed + 1);
    for (int i = 7; i < argc && nhosts < MAX_HOSTS; i++) {
        char *fd = strchr(argv[i], '='), *addr = fd ? strchr(fd + 1, '=') : NULL;
        if (!fd || !addr) { fprintf(stderr, "netlab_relay: bad host %s\n", argv[i]); return 2; }
        host_t *h = &hosts[nhosts++];
        snprintf(h->name, sizeof h->name, "%.*s", (int)(fd - argv[i]), argv[i]);
        h->fd = atoi(fd + 1);
        struct in_addr a;
        if (inet_pton(AF_INET, addr + 1, &a) != 1) { fprintf(stderr, "netlab_relay: bad address %s\n", addr + 1); return 2; }
        h->addr = a.s_addr;
    }
    const char *scheduling = getenv("NETLAB_SCHEDULING") ? getenv("NETLAB_SCHEDULING") : "inherited";
    struct sigaction sa = {0};
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    struct pollfd pfd[MAX_HOSTS];
    for (int i = 0; i < nhosts; i++) { pfd[i].fd = hosts[i].fd; pfd[i].events = POLLIN; }
    static unsigned char buf[MTU];
    uint64_t seq = 0;
    int64_t last_stats = now_us();
    while (!stop) {
        int64_t t = now_us();
        while (heap_len && heap[0].due <= t) {
            item_t it = pop();
            if (write(hosts[it.to].fd, it.data, it.len) == it.len) hosts[it.to].received++;
            else dropped++;     /* the host's queue is full: the kernel would drop it too */
            free(it.data);
        }
        int timeout = 500;
        if (heap_len) {
            int64_t wait = heap[0].due - now_us();
            timeout = wait <= 0 ? 0 : (int)((wait + 999) / 1000);
        }
        /* poll's resolution is 1 ms: sleep the rest of a sub-millisecond wait precisely */
        if (heap_len && timeout == 1 && heap[0].due - now_us() < 1000) timeout = 0;
        int ready = poll(pfd, nhosts, timeout);
        if (ready < 0) { if (errno == EINTR) continue; perror("netlab_relay: poll"); break; }
        if (ready == 0 && heap_len) {
            int64_t wait = heap[0].due - now_us();
            if (wait > 0 && wait < 1000) { struct timespec ts = {0, wait * 1000}; nanosleep(&ts, NULL); }
        }
        for (int s = 0; s < nhosts; s++) {
            if (!(pfd[s].revents & POLLIN)) continue;
            for (int burst = 0; burst < 64; burst++) {
                ssize_t n = read(hosts[s].fd, buf, sizeof buf);
                if (n <= 0) break;
                if (n < 20 || (buf[0] >> 4) != 4) continue;      /* IPv6 and runts: the hosts have IPv4 only */
                hosts[s].sent++;
                uint32_t dst;
                memcpy(&dst, buf + 16, 4);
                int first = buf[16], targets[MAX_HOSTS], nt = 0;
                if ((first >= 224 && first <= 239) || dst == 0xFFFFFFFFu) {
                    for (int k = 0; k < nhosts; k++) if (k != s) targets[nt++] = k;
                    multicast++;
                } else {
                    for (int k = 0; k < nhosts; k++) if (hosts[k].addr == dst) targets[nt++] = k;
                    if (!nt) { unroutable++; continue; }
                }
                for (int j = 0; j < nt; j++) {
                    if (loss > 0 && uniform() < loss) { dropped++; continue; }
                    forwarded++;
                    bytes += n;
                    item_t it;
                    it.to = targets[j];
                    it.len = (int)n;
                    it.seq = ++seq;
                    if (reorder > 0 && uniform() < reorder) { it.due = now_us(); reordered++; }
                    else {
                        double d = delay_us + (jitter_us ? (2.0 * uniform() - 1.0) * jitter_us : 0.0);
                        it.due = now_us() + (d > 0 ? (int64_t)d : 0);
                    }
                    it.data = malloc(n);
                    if (!it.data) { perror("netlab_relay: malloc"); return 1; }
                    memcpy(it.data, buf, n);
                    push(it);
                }
            }
        }
        if (now_us() - last_stats > 1000000) { write_stats(scheduling); last_stats = now_us(); }
    }
    write_stats(scheduling);
    return 0;
}

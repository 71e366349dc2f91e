/* retargetd: a lock-free single-producer single-consumer ring of
 * fixed-size entries.
 *
 * It carries reports from a device's reader thread (the one producer) to
 * the event loop (the one consumer) without a lock: neither side can ever
 * wait for the other, so a reader stuck in the kernel cannot stall a solve
 * and a long solve cannot stall a reader (it only fills the ring). Storage
 * is allocated once, at init; push and pop copy one entry and allocate
 * nothing. A push to a full ring fails and is counted (the entry is lost):
 * the consumer is behind, and the newest data is not worth blocking the
 * producer for — the same choice as the streams' one-slot mailbox.
 *
 * head and tail only grow (mod 2^32; the capacity is a power of two, so
 * head - tail is the fill level even across the wrap). The producer
 * writes the entry and then publishes head with release order; the
 * consumer reads head with acquire order, copies the entry, and then
 * publishes tail with release order, which the producer reads with
 * acquire order before reusing the slot. Each index sits on its own cache
 * line so the two threads do not bounce one line between them.
 *
 * Waking the consumer is the caller's business (rd_device.c writes an
 * eventfd after each push).
 */
#ifndef RD_RING_H
#define RD_RING_H

#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>

#include "rt_error.h"

typedef struct rd_ring {
	_Atomic uint32_t head; /* next slot the producer writes */
	char pad0[64 - sizeof(uint32_t)];
	_Atomic uint32_t tail; /* next slot the consumer reads */
	char pad1[64 - sizeof(uint32_t)];
	_Atomic uint64_t full; /* pushes refused because the ring was full */
	uint32_t mask;         /* capacity - 1 */
	size_t elem;           /* bytes per entry */
	unsigned char *buf;    /* capacity * elem */
} rd_ring;

/* capacity: a power of two, 2 .. 2^20. */
int rd_ring_init(rd_ring *r, uint32_t capacity, size_t elem, rt_err *err);
void rd_ring_free(rd_ring *r);
/* Empty the ring (only while neither side is running). */
void rd_ring_reset(rd_ring *r);

/* Producer: copy e in; 0, or -1 if the ring is full (counted in full). */
int rd_ring_push(rd_ring *r, const void *e);
/* Consumer: copy the oldest entry out; 1, or 0 if the ring is empty. */
int rd_ring_pop(rd_ring *r, void *e);
/* Entries waiting (exact for the consumer; a snapshot for anyone else). */
uint32_t rd_ring_count(rd_ring *r);
uint32_t rd_ring_capacity(const rd_ring *r);

#endif

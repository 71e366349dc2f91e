#include "rd_ring.h"

#include <stdlib.h>
#include <string.h>

int rd_ring_init(rd_ring *r, uint32_t capacity, size_t elem, rt_err *err)
{
	memset(r, 0, sizeof *r);
	if (capacity < 2 || capacity > (1u << 20) || (capacity & (capacity - 1)) || !elem)
		return rt_err_set(err, RT_ERR_INVALID,
		                  "ring: capacity %u is not a power of two in 2..2^20", capacity);
	r->buf = calloc(capacity, elem);
	if (!r->buf)
		return rt_err_set(err, RT_ERR_NOMEM, "ring: out of memory");
	r->mask = capacity - 1;
	r->elem = elem;
	atomic_init(&r->head, 0);
	atomic_init(&r->tail, 0);
	atomic_init(&r->full, 0);
	return 0;
}

void rd_ring_free(rd_ring *r)
{
	free(r->buf);
	r->buf = NULL;
}

void rd_ring_reset(rd_ring *r)
{
	atomic_store(&r->head, 0);
	atomic_store(&r->tail, 0);
}

int rd_ring_push(rd_ring *r, const void *e)
{
	uint32_t h = atomic_load_explicit(&r->head, memory_order_relaxed);
	uint32_t t = atomic_load_explicit(&r->tail, memory_order_acquire);
	if (h - t > r->mask) {
		atomic_fetch_add_explicit(&r->full, 1, memory_order_relaxed);
		return -1;
	}
	memcpy(r->buf + (size_t)(h & r->mask) * r->elem, e, r->elem);
	atomic_store_explicit(&r->head, h + 1, memory_order_release);
	return 0;
}

int rd_ring_pop(rd_ring *r, void *e)
{
	uint32_t t = atomic_load_explicit(&r->tail, memory_order_relaxed);
	uint32_t h = atomic_load_explicit(&r->head, memory_order_acquire);
	if (h == t)
		return 0;
	memcpy(e, r->buf + (size_t)(t & r->mask) * r->elem, r->elem);
	atomic_store_explicit(&r->tail, t + 1, memory_order_release);
	return 1;
}

uint32_t rd_ring_count(rd_ring *r)
{
	uint32_t t = atomic_load_explicit(&r->tail, memory_order_acquire);
	uint32_t h = atomic_load_explicit(&r->head, memory_order_acquire);
	return h - t;
}

uint32_t rd_ring_capacity(const rd_ring *r)
{
	return r->mask + 1;
}

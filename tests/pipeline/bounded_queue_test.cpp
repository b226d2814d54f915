#include <gtest/gtest.h>

#include <atomic>
#include <thread>

#include "orbeez/framework/bounded_queue.h"

namespace orbeez {
namespace {

TEST(BoundedQueue, DropsWhenFullUnderTheDropPolicy) {
  BoundedQueue<int> q(2);
  EXPECT_EQ(q.push(1, false), PushResult::pushed);
  EXPECT_EQ(q.push(2, false), PushResult::pushed);
  EXPECT_TRUE(q.full());
  EXPECT_EQ(q.push(3, false), PushResult::dropped);
  EXPECT_EQ(q.pop(), 1);
  EXPECT_EQ(q.pop(), 2);
  EXPECT_EQ(q.size(), 0u);
}

TEST(BoundedQueue, BlockingPushWaitsForRoom) {
  BoundedQueue<int> q(1);
  ASSERT_EQ(q.push(1, true), PushResult::pushed);
  std::atomic<bool> pushed{false};
  std::thread producer([&] {
    EXPECT_EQ(q.push(2, true), PushResult::pushed);
    pushed = true;
  });
  // The producer cannot finish before the consumer makes room.
  EXPECT_EQ(q.pop(), 1);
  producer.join();
  EXPECT_TRUE(pushed);
  EXPECT_EQ(q.pop(), 2);
}

TEST(BoundedQueue, CloseDrainsThenEndsTheStream) {
  BoundedQueue<int> q(4);
  q.push(7, true);
  q.push(8, true);
  q.close();
  EXPECT_EQ(q.push(9, true), PushResult::closed);
  EXPECT_EQ(q.pop(), 7);
  EXPECT_EQ(q.pop(), 8);
  EXPECT_EQ(q.pop(), std::nullopt);
  EXPECT_EQ(q.try_pop(), std::nullopt);
}

TEST(BoundedQueue, CloseWakesABlockedProducerAndConsumer) {
  BoundedQueue<int> full(1);
  full.push(1, true);
  std::thread producer([&] { EXPECT_EQ(full.push(2, true), PushResult::closed); });
  BoundedQueue<int> empty(1);
  std::thread consumer([&] { EXPECT_EQ(empty.pop(), std::nullopt); });
  full.close();
  empty.close();
  producer.join();
  consumer.join();
}

TEST(BoundedQueue, ManyProducersOneConsumerLoseNothingWhenBlocking) {
  BoundedQueue<int> q(3);
  const int producers = 4, per_producer = 500;
  std::vector<std::thread> threads;
  for (int p = 0; p < producers; ++p)
    threads.emplace_back([&, p] {
      for (int i = 0; i < per_producer; ++i) q.push(p * per_producer + i, true);
    });
  long long sum = 0;
  int count = 0;
  std::thread consumer([&] {
    while (auto v = q.pop()) {
      sum += *v;
      ++count;
    }
  });
  for (auto& t : threads) t.join();
  q.close();
  consumer.join();
  const long long n = producers * per_producer;
  EXPECT_EQ(count, n);
  EXPECT_EQ(sum, n * (n - 1) / 2);
}

}  // namespace
}  // namespace orbeez
